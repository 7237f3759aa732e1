"""The notebooks in notebooks/ execute from top to bottom without an error (nbclient),
and every plotting cell shows its figure (an ``image/png`` output).

The kernel is this interpreter (``sys.executable``) through a kernelspec written for
the test, so a fresh virtual environment needs nothing but ``pip install '.[dev]'``;
it starts in notebooks/ as a user's would.
"""

import json
import os
import re
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
KERNEL = "spinectl-test-python"
#: A code cell that draws: a figure function, pyplot, an Image or a figure as its value.
PLOTTING = re.compile(r"(_figure\(|\bplt\.|\.subplots\(|\bImage\(|^\s*fig\s*$)", re.M)
#: Notebooks whose figures are known to be lost, and why.
KNOWN: dict = {}  # notebook stem -> why it is expected to fail (none now)


@pytest.fixture(scope="module")
def kernel_env(tmp_path_factory):
    """JUPYTER_PATH with a kernelspec that runs ipykernel in this interpreter."""
    home = tmp_path_factory.mktemp("jupyter")
    spec = home / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "spinectl test (this interpreter)", "language": "python"}))
    env = dict(os.environ)
    env["JUPYTER_PATH"] = os.pathsep.join([str(home), env.get("JUPYTER_PATH", "")]).strip(
        os.pathsep)
    # the package as the tests see it (an editable install or this source tree)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).strip(os.pathsep)
    env["MPLBACKEND"] = "Agg"
    return env


def test_there_are_four_notebooks():
    names = [p.name for p in NOTEBOOKS]
    assert len(names) == 4, names


def plotting_cells_without_image(nb) -> list[int]:
    """Indices of the code cells that draw (:data:`PLOTTING`) but have no image/png output."""
    out = []
    for k, c in enumerate(nb.cells):
        if c.cell_type == "code" and PLOTTING.search(c.source):
            if not any("image/png" in o.get("data", {}) for o in c.get("outputs", [])):
                out.append(k)
    return out


def test_the_image_check_catches_a_figure_shown_as_text():
    nb = nbformat.v4.new_notebook()
    shown = nbformat.v4.new_code_cell("fig = idplots.fit_figure(fit)\nfig")
    shown.outputs = [nbformat.v4.new_output("display_data", data={"image/png": "iVBOR"})]
    lost = nbformat.v4.new_code_cell("fig = idplots.fit_figure(fit)\nfig")
    lost.outputs = [nbformat.v4.new_output("execute_result",
                                           data={"text/plain": "<Figure size 1500x480>"})]
    plain = nbformat.v4.new_code_cell("print(1)")
    nb.cells = [shown, lost, plain]
    assert plotting_cells_without_image(nb) == [1]


@pytest.mark.slow
@pytest.mark.parametrize("path", [pytest.param(p, marks=pytest.mark.xfail(
    reason=KNOWN[p.stem], strict=False)) if p.stem in KNOWN else p for p in NOTEBOOKS],
    ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, kernel_env, monkeypatch):
    monkeypatch.setenv("JUPYTER_PATH", kernel_env["JUPYTER_PATH"])
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name=KERNEL,
                                     resources={"metadata": {"path": str(path.parent)}})
    client.execute(env=kernel_env)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    assert all(c.get("execution_count") for c in nb.cells if c.cell_type == "code")
    assert not plotting_cells_without_image(nb), "plotting cells without a figure"
