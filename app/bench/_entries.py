"""The benchmark's entries (Table I rows) and scenes: one table each, labels derived.

An entry is a core method (:data:`tsvec_core.METHODS`) with benchmark settings of its own:
``tsvec-paper`` is TSVEC with the paper's literal update (``PlanConfig(variant="paper")``), run
beside the default. Labels come from the core's registry plus the entry's note; the Table I
order, the single-trajectory group and the plot colours are read from :data:`ENTRIES`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from tsvec_core import method_spec


@dataclasses.dataclass(frozen=True)
class BenchEntry:
    """One benchmark entry: ``name`` (run files, ``--methods``), the core ``method`` behind it,
    ``overrides`` of its PlanConfig, a ``note`` for its label and its plot ``color``."""

    name: str
    color: str
    method: str = ""  # default: the entry's name
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    note: str = ""

    @property
    def core(self) -> str:
        return self.method or self.name

    @property
    def label(self) -> str:
        base = method_spec(self.core).label
        return f"{base} ({self.note})" if self.note else base


#: Table I order: the single-trajectory group, then the particle group. (A core method missing
#: from tsvec_core.METHODS fails here, at import, through the labels.)
ENTRIES: tuple[BenchEntry, ...] = (
    BenchEntry("lbfgs", "#8c564b"),
    BenchEntry("ipopt", "#9467bd"),
    BenchEntry("gn", "#1f77b4"),
    BenchEntry("se", "#7f7f7f"),
    BenchEntry("batch-gn", "#ff7f0e"),
    BenchEntry("tsvec-paper", "#e377c2", "tsvec", {"variant": "paper"}, "paper update"),
    BenchEntry("tsvec", "#d62728"),
)
ENTRY: Mapping[str, BenchEntry] = MappingProxyType({e.name: e for e in ENTRIES})
METHOD_ORDER = tuple(ENTRY)
METHOD_LABEL: Mapping[str, str] = MappingProxyType({e.name: e.label for e in ENTRIES})
METHOD_COLOR: Mapping[str, str] = MappingProxyType({e.name: e.color for e in ENTRIES})
#: Entries that plan one deterministic trajectory: they run once per scene, for every seed.
SINGLE = tuple(e.name for e in ENTRIES if not method_spec(e.core).particles)


def core_method(method: str) -> str:
    """The tsvec_core method behind a benchmark entry (``tsvec-paper`` -> ``tsvec``)."""
    return ENTRY[method].core


BENCH_SCENES = ("mustardbottle", "pig", "spot", "bunny", "hand", "torus")
SCENE_LABEL = {
    "mustardbottle": "Must",
    "pig": "Pig",
    "spot": "Spot",
    "bunny": "Bunny",
    "hand": "Hand",
    "torus": "Torus",
    "cylinder": "Pot",
}

#: The paper's Table I (tsvec_paper.tex, tab:method_comparison): (V_s, V_a, V_f, V_e, V, iter, s).
#: ``None`` = the paper's dash (method failure).
PAPER_TABLE: dict[str, dict[str, tuple | None]] = {
    "mustardbottle": {
        "lbfgs": (2.26e-2, 7.02e-4, 2.31e-4, 1.87e-1, 2.10e-1, 153, 3.16),
        "ipopt": (1.67e-2, 9.48e-3, 1.06e-3, 1.07e-1, 1.34e-1, 1000, 600),
        "gn": (7.84e-3, 1.67e-3, 9.82e-4, 1.41e-1, 1.51e-1, 58, 0.392),
        "se": (1.37e-1, 2.23e0, 2.98e-2, 3.86e-1, 2.79e0, 9999, 220),
        "batch-gn": (6.32e-3, 1.81e-3, 8.84e-4, 1.24e-1, 1.33e-1, 116, 12.1),
        "tsvec": (1.78e-3, 1.98e-4, 2.12e-4, 8.88e-2, 9.10e-2, 1000, 138),
    },
    "pig": {
        "lbfgs": None,
        "ipopt": (3.37e-3, 4.87e-3, 1.62e-4, 3.95e-1, 4.03e-1, 499, 128),
        "gn": (3.29e-3, 6.28e-4, 4.57e-5, 2.97e-2, 3.37e-2, 52, 0.441),
        "se": (1.47e-2, 1.63e-1, 6.35e-3, 6.18e-1, 8.02e-1, 9999, 249),
        "batch-gn": (2.69e-3, 3.97e-4, 4.51e-5, 2.68e-2, 2.99e-2, 123, 14.0),
        "tsvec": (1.16e-3, 1.33e-4, 7.68e-6, 9.42e-3, 1.07e-2, 1000, 145),
    },
    "spot": {
        "lbfgs": (1.97e-2, 3.32e-2, 5.44e-3, 5.11e-1, 5.69e-1, 137, 9.58),
        "ipopt": (5.20e-3, 6.94e-3, 4.28e-4, 3.16e-1, 3.28e-1, 1000, 290),
        "gn": (2.04e-3, 7.91e-4, 4.02e-5, 1.87e-1, 1.90e-1, 40, 0.359),
        "se": (1.22e-1, 8.45e-1, 9.57e-3, 1.28e0, 2.26e0, 9999, 244),
        "batch-gn": (1.58e-3, 3.84e-4, 2.29e-5, 1.79e-2, 1.99e-2, 119, 13.6),
        "tsvec": (1.17e-3, 2.54e-4, 9.04e-6, 6.86e-3, 8.29e-3, 1000, 144),
    },
    "bunny": {
        "lbfgs": (7.21e-3, 6.24e-3, 7.15e-4, 1.34e-1, 1.48e-1, 262, 3.88),
        "ipopt": (5.42e-3, 4.50e-3, 5.15e-4, 1.16e-1, 1.26e-1, 199, 38.8),
        "gn": (5.56e-3, 2.69e-3, 3.73e-4, 7.74e-2, 8.60e-2, 36, 0.317),
        "se": (2.06e-2, 8.98e-2, 4.44e-3, 2.44e-1, 3.59e-1, 9999, 224),
        "batch-gn": (4.44e-3, 2.00e-3, 2.61e-4, 3.65e-2, 4.32e-2, 107, 11.5),
        "tsvec": (3.81e-3, 1.59e-3, 2.19e-4, 1.78e-2, 2.34e-2, 1000, 138),
    },
    "hand": {
        "lbfgs": (7.34e-3, 5.10e-3, 1.38e-3, 5.22e-1, 5.36e-1, 70, 3.04),
        "ipopt": (3.61e-3, 2.16e-3, 2.88e-4, 3.07e-1, 3.13e-1, 256, 61.3),
        "gn": (1.01e-2, 2.29e-3, 3.12e-3, 1.50e-1, 1.66e-1, 49, 0.412),
        "se": (2.39e-2, 1.86e-2, 2.04e-3, 6.79e-1, 7.24e-1, 9999, 230),
        "batch-gn": (6.76e-3, 1.51e-3, 5.08e-4, 9.97e-2, 1.08e-1, 150, 16.3),
        "tsvec": (4.49e-3, 6.81e-4, 2.83e-4, 6.83e-2, 7.38e-2, 1000, 139),
    },
    "torus": {
        "lbfgs": (3.71e-2, 1.95e-2, 1.98e-3, 7.41e-1, 8.00e-1, 114, 9.47),
        "ipopt": (9.31e-3, 1.26e-2, 1.03e-3, 6.39e-1, 6.62e-1, 1000, 274),
        "gn": (3.66e-3, 5.56e-4, 9.50e-5, 1.78e-1, 1.83e-1, 60, 0.525),
        "se": (5.87e-2, 4.44e-1, 1.72e-2, 9.16e-1, 1.44e0, 9999, 254),
        "batch-gn": (3.09e-3, 4.58e-4, 5.51e-5, 8.74e-2, 9.10e-2, 294, 32.6),
        "tsvec": (2.99e-3, 6.88e-4, 2.63e-4, 5.68e-2, 6.08e-2, 1000, 140),
    },
}
