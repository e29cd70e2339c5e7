"""Training text-conditioned affordance models on a run's tuples (paper 3.2), and writing their
predictions in the tuple schema for `textaff eval`.

    models.py      the models (CLIPSeg extension, MDETR adapter) behind one interface, by name
    text.py        the model's text and the ablations (no verbs / no objects / no text)
    tokenizer.py   the word-level tokenizer of randomly initialised models
    data.py        batches of a run's split in a fixed order
    trainer.py     the loop: losses, mixed precision, validation, resumable checkpoints
    checkpoint.py  the checkpoint folder
    predict.py     a checkpoint's predictions for a run's tuples, as a tuple-schema table
"""

from .trainer import TrainConfig, TrainResult, train

__all__ = ["TrainConfig", "TrainResult", "train"]
