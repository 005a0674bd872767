"""Optional parts of the install: what only some users need is an extra, not a dependency.

``pip install insproc`` (``pip install .``) reads every log format, solves, diagnoses and exports
KML, GPX and GeoJSON. The heavy libraries behind the other outputs are extras (pyproject.toml):

* ``html``: matplotlib, for ``diagnose --html`` (the plots of the report);
* ``parquet``: pyarrow, for ``--export parquet`` / ``insproc export --format parquet``;
* ``batch``: both, for ``insproc batch`` (a report and ``fleet.parquet`` per fleet);
* ``dask``: those and Dask distributed, for ``insproc batch --scheduler``;
* ``all``: everything; ``test`` pulls everything the tests need.

A command that needs a missing extra says so in one line, before it starts any work.
"""

from __future__ import annotations

import importlib

from .errors import InsprocError

#: import name -> (distribution users install, the insproc extra that pulls it)
MODULES = {
    "matplotlib": ("matplotlib", "html"),
    "pyarrow": ("pyarrow", "parquet"),
    "distributed": ("dask[distributed]", "dask"),
}


class MissingExtraError(InsprocError):
    """A feature needs a library of an optional extra that is not installed."""


def require(module: str, feature: str, extra: str | None = None) -> None:
    """Raise :class:`MissingExtraError` naming ``feature`` and the extra to install when
    ``module`` cannot be imported (``extra`` overrides the module's own extra, e.g. ``batch``
    for a feature that needs several of them)."""
    try:
        importlib.import_module(module)
    except ImportError:
        dist, own_extra = MODULES[module]
        name = extra or own_extra
        raise MissingExtraError(
            f"{feature} needs {dist}, which is not installed: pip install 'insproc[{name}]' "
            f"(from a clone: pip install '.[{name}]')") from None
