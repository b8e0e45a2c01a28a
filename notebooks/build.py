"""Execute the reproduction notebook and store it with its outputs (text and figures).

Usage (from the repository root)::

    python notebooks/build.py [--timeout 900]

The notebook runs in ``notebooks/`` with the real flights from ``$JAXNAV_DATA`` or
``../shared/data`` beside the checkout (as the test suite reads them), and is written back in
place, so that a reader sees its tables and figures without running it.  Stored figures are
scaled to at most 900 px wide and saved with a 128-colour palette (a few hundred kB in all), and
cell timing metadata is dropped, to keep the stored file small and stable between builds.  ``tests/test_notebook.py`` executes the
same notebook.
"""

from __future__ import annotations

import argparse
import base64
import io
import os
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NB = Path(__file__).resolve().parent / "reproduce_paper.ipynb"
MAX_WIDTH = 900


def shrink_png(data: str, max_width: int = MAX_WIDTH) -> str:
    """A base64 PNG scaled to ``max_width`` and re-encoded with a 128-colour palette."""
    from PIL import Image

    im = Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB")
    if im.width > max_width:
        im = im.resize((max_width, round(im.height * max_width / im.width)), Image.Resampling.LANCZOS)
    buf = io.BytesIO()
    im.quantize(colors=128).save(buf, format="PNG", optimize=True)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def shrink(nb) -> None:
    """Shrink every stored PNG output of the notebook in place."""
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            data = out.get("data", {})
            if "image/png" in data:
                data["image/png"] = shrink_png(data["image/png"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timeout", type=int, default=900, help="per-cell timeout [s]")
    args = ap.parse_args(argv)
    os.environ.setdefault("JAXNAV_DATA", str(NB.parents[2] / "shared" / "data"))
    nb = nbformat.read(NB, as_version=4)
    NotebookClient(
        nb, timeout=args.timeout, kernel_name="python3", resources={"metadata": {"path": str(NB.parent)}}
    ).execute()
    for cell in nb.cells:
        cell.metadata.pop("execution", None)
    shrink(nb)
    errors = [
        o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"
    ]
    if errors:
        print(f"{NB}: a cell raised {errors[0].get('ename')}; not written", file=sys.stderr)
        return 1
    nbformat.write(nb, NB)
    print(f"wrote {NB} ({NB.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
