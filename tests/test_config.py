import pytest

from textaff_pipeline.config import ConfigError, RunConfig, load_config


def test_defaults_and_dotted_overrides(tmp_path):
    base = load_config()
    assert base == RunConfig()
    cfg = load_config(None, {"homography.feature": "orb", "shard_size": 3})
    assert cfg.homography.feature == "orb" and cfg.shard_size == 3
    assert cfg.hash() != base.hash()
    # the same settings give the same hash, whatever the way they were given
    p = tmp_path / "c.yaml"
    p.write_text("homography:\n  feature: orb\nshard_size: 3\n")
    assert load_config(p).hash() == cfg.hash()


def test_unknown_keys_are_errors(tmp_path):
    with pytest.raises(ConfigError, match="homography.featur"):
        load_config(None, {"homography.featur": "orb"})
    p = tmp_path / "c.yaml"
    p.write_text("nope: 1\n")
    with pytest.raises(ConfigError, match="nope"):
        load_config(p)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_shipped_presets_load_and_default_is_the_defaults():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "configs"
    presets = sorted(root.glob("*.yaml"))
    assert (root / "default.yaml") in presets
    assert load_config(root / "default.yaml") == RunConfig()  # the file documents the real defaults
    for p in presets:
        load_config(p)  # every preset names only known keys
