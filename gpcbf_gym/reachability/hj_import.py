"""Importing the optional ``hj_reachability`` (the ``hj`` extra) with an install hint, for the
grid's conversion and the hj refine backend alike."""
from __future__ import annotations

from typing import Any

__all__ = ["import_hj"]


def import_hj() -> Any:
    """The ``hj_reachability`` module.

    :raises ImportError: it is not installed (the message names the extra).
    """
    from .._extras import install_hint

    try:
        import hj_reachability as hj
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(f"the hj_reachability backend needs the optional 'hj' extra: {install_hint('hj')}") from exc
    return hj
