"""The report page from a ReportData: Jinja2 templates shipped with the package
(`report/templates/`, one file per section, autoescaped), the charts' geometry from charts.py
and a few number formats as filters. Every value reaches the page through the template
engine's escaping; nothing here builds markup."""

from __future__ import annotations

import math
import time
from functools import lru_cache
from typing import Any

from jinja2 import Environment, PackageLoader, StrictUndefined, select_autoescape

from .. import __version__
from .charts import VERB_SERIES, histogram, stacked_bars
from .figures import CARD_FIGURES, FIGURES, PAPER_ROW, ReportData


def fmt(v: float | None, digits: int = 3) -> str:
    """A figure for reading: '–' when missing, an integer as such, else `digits` significant digits."""
    if v is None or not math.isfinite(v):
        return "–"
    if float(v).is_integer() and abs(v) < 1e9:
        return str(int(v))
    return f"{v:.{digits}g}"


def num_attr(v: float | None) -> str:
    """A figure for a data-* attribute the page's script sorts on: exact, '' when missing."""
    return "" if v is None or not math.isfinite(v) else repr(float(v))


def share(n: int, total: int) -> str:
    return f"{n} ({100.0 * n / total:.0f} %)" if total else str(n)


def thousands(n: int) -> str:
    return f"{n:,}"


def _finalize(v: Any) -> Any:
    return "" if v is None else v  # a missing value prints as nothing, not "None"


@lru_cache(maxsize=1)
def environment() -> Environment:
    """The template environment: the package's templates, autoescaped (every template, the
    .html ones by name and any other by default), undefined names an error."""
    env = Environment(loader=PackageLoader("textaff_pipeline.report", "templates"),
                      autoescape=select_autoescape(("html", "xml"), default_for_string=True, default=True),
                      undefined=StrictUndefined, finalize=_finalize, trim_blocks=True, lstrip_blocks=True)
    env.filters.update(fmt=fmt, num_attr=num_attr, share=share, thousands=thousands)
    return env


def render_html(data: ReportData) -> str:
    """The whole page as one string (no external resources)."""
    verbs = stacked_bars([(v.verb, (v.hand, v.tool)) for v in data.top_verbs], VERB_SERIES)
    hists = [histogram([t.figure(q) for t in data.tuples], q.label, q.unit) for q in FIGURES]
    page = environment().get_template("page.html").render(
        data=data, figures=FIGURES, card_figures=CARD_FIGURES, paper=PAPER_ROW, verbs_chart=verbs,
        histograms=hists, generated=time.strftime("%Y-%m-%d %H:%M:%S", time.localtime()), version=__version__)
    return page if page.endswith("\n") else page + "\n"
