"""Build the API reference from the docstrings with pdoc: ``python docs/build_api.py`` → ``docs/api/``.

Install the generator first: ``pip install -e ".[docs]"``. Open ``docs/api/index.html``. The pages are the
public modules below, one page per package listing its ``__all__``; private modules (a leading ``_``) and the
command-line internals are left out.

pdoc imports every module it documents. A module whose optional extra is not installed (``training`` needs
``[train]``) is skipped with a note, so the build works on any install; install the extras to document them.

Options: ``--out DIR`` (default ``docs/api``), ``--modules NAME ...`` (a subset, e.g. for a quick look).
"""
from __future__ import annotations

import argparse
import importlib
import re
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: the public modules, in the order of the layers of docs/design.md
MODULES = [
    "gpcbf_gym",  # with gpcbf_gym.dynamics, which its __all__ names
    "gpcbf_gym.grid2d",
    "gpcbf_gym.worlds",
    "gpcbf_gym.envs",
    "gpcbf_gym.envs.ros2",
    "gpcbf_gym.mapping",
    "gpcbf_gym.barriers",
    "gpcbf_gym.reachability",
    "gpcbf_gym.filters",
    "gpcbf_gym.certified",
    "gpcbf_gym.wrappers",
    "gpcbf_gym.baselines",
    "gpcbf_gym.methods",
    "gpcbf_gym.policies",
    "gpcbf_gym.planning",
    "gpcbf_gym.episode",
    "gpcbf_gym.bench",
    "gpcbf_gym.replay",
    "gpcbf_gym.training",
]
#: never documented: private modules and the argument parsers (``gpcbf-gym <command> --help`` documents those)
EXCLUDE = [r"!.*\._", r"!gpcbf_gym\.cli(\..*)?$"]


def _load(name: str) -> None:
    """Import ``name`` and bind every name of its ``__all__`` in the module's namespace. pdoc reads
    ``__all__`` from the module's ``__dict__``, so a name the package imports lazily (a module
    ``__getattr__``, e.g. ``gpcbf_gym.barriers.RefinedBarrier``) would otherwise be left off its page."""
    module = importlib.import_module(name)
    for attr in getattr(module, "__all__", ()):
        if attr not in vars(module):
            try:
                setattr(module, attr, getattr(module, attr))
            except AttributeError:
                pass  # pdoc imports a submodule named in __all__ itself


def _optional_missing(error: ImportError) -> str | None:
    """The missing package when ``error`` is an absent optional dependency, else None."""
    missing = getattr(error, "name", None)
    if missing is None:  # gymnasium's DependencyNotInstalled carries only a message
        cause = error.__cause__ or error.__context__
        missing = getattr(cause, "name", None) if isinstance(cause, ImportError) else str(error)
    return None if missing is None or str(missing).split(".")[0] == "gpcbf_gym" else str(missing)


def build(out: Path, modules: list[str] | None = None) -> tuple[list[str], dict[str, str]]:
    """Write the HTML reference of ``modules`` (default: :data:`MODULES`, with their public
    submodules) into ``out``. Return the documented module names and the skipped ones (name → the
    missing optional package). An import error that is not a missing optional package propagates."""
    import pdoc
    import pdoc.extract
    import pdoc.render

    skipped: dict[str, str] = {}

    def loads(name: str) -> bool:
        """Import ``name``; False (and noted in ``skipped``) when an optional extra is missing."""
        try:
            _load(name)
        except ImportError as e:
            missing = _optional_missing(e)
            if missing is None:
                raise
            skipped[name] = missing
            return False
        return True

    # before pdoc walks a package: pdoc's walk reads the names of its __all__ and stops at the first error
    specs = [name for name in modules or MODULES if loads(name)]
    specs += EXCLUDE
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Error loading ", module="pdoc")  # reported below
        names = pdoc.extract.walk_specs(specs)
    for name in names:
        if any(name == s or name.startswith(s + ".") for s in skipped):
            continue
        if not loads(name):
            specs.append("!" + re.escape(name) + r"(\.|$)")
    pdoc.render.configure(docformat="restructuredtext", show_source=False,
                          footer_text=f"gpcbf_gym {importlib.import_module('gpcbf_gym').__version__}")
    documented = pdoc.extract.walk_specs(specs)
    with warnings.catch_warnings():
        # a NamedTuple's generated __init__ evaluates its string annotations outside the module (np is unknown
        # there); pdoc then shows them as written, which is right
        warnings.filterwarnings("ignore", message=r"Error parsing type annotation .* for .*\.__init__\. Import of np",
                                module="pdoc")
        pdoc.pdoc(*specs, output_directory=out)
    return documented, skipped


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "api")
    parser.add_argument("--modules", nargs="+", default=None, metavar="NAME")
    args = parser.parse_args(argv)
    try:
        import pdoc  # noqa: F401
    except ImportError:
        print('docs/build_api.py needs pdoc: pip install -e ".[docs]"', file=sys.stderr)
        return 2
    start = time.perf_counter()
    documented, skipped = build(args.out, args.modules)
    for name, missing in skipped.items():
        print(f"skipped {name}: it needs {missing}, which is not installed (an optional extra)", file=sys.stderr)
    print(f"{len(documented)} modules → {args.out / 'index.html'} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
