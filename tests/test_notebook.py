"""The reproduction notebook runs top to bottom (nbclient), on simulated and on real data."""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NB = Path(__file__).resolve().parents[1] / "notebooks" / "reproduce_paper.ipynb"


@pytest.mark.slow
def test_reproduce_paper_notebook_executes(shared_data):
    nb = nbformat.read(NB, as_version=4)
    env_before = os.environ.get("JAXNAV_DATA")
    os.environ["JAXNAV_DATA"] = str(shared_data)
    try:
        NotebookClient(
            nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NB.parent)}}
        ).execute()
    finally:
        if env_before is None:
            os.environ.pop("JAXNAV_DATA", None)
        else:
            os.environ["JAXNAV_DATA"] = env_before
    outputs = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "two_level" in outputs and "common range offset" in outputs
    assert not any(
        o.get("output_type") == "error" for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
    )
