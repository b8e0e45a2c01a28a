"""Check that the built API reference documents every public function and class of jaxnav.

Usage (after ``sphinx-build -W -b html docs docs/_build/html``)::

    python docs/check_api.py [docs/_build/html]

Walks every module under ``jaxnav/``, takes the public functions and classes it defines (names
without a leading underscore whose ``__module__`` is the module itself), and looks for each one's
anchor (``id="jaxnav.module.name"``) in the module's generated page ``api/jaxnav.module.html``.
Exits 1 and lists what is missing.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def public_objects() -> dict[str, list[str]]:
    """Module name → the public functions and classes it defines."""
    sys.path.insert(0, str(ROOT))
    import jaxnav

    names = ["jaxnav"] + [m.name for m in pkgutil.walk_packages(jaxnav.__path__, "jaxnav.")]
    out = {}
    for name in sorted(names):
        mod = importlib.import_module(name)
        out[name] = sorted(
            k
            for k, v in vars(mod).items()
            if not k.startswith("_")
            and (inspect.isfunction(v) or inspect.isclass(v))
            and getattr(v, "__module__", None) == name
        )
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    html = Path(argv[0]) if argv else ROOT / "docs" / "_build" / "html"
    missing, n = [], 0
    for module, objs in public_objects().items():
        page = html / "api" / f"{module}.html"
        if not page.exists():
            missing.append(f"{module}: no page {page}")
            continue
        text = page.read_text(encoding="utf-8")
        for obj in objs:
            n += 1
            if f'id="{module}.{obj}"' not in text:
                missing.append(f"{module}.{obj}")
    if missing:
        print(f"{len(missing)} public name(s) missing from the API reference:", *missing, sep="\n  ")
        return 1
    print(f"API reference complete: {n} public functions and classes in {len(public_objects())} modules")
    return 0


if __name__ == "__main__":
    sys.exit(main())
