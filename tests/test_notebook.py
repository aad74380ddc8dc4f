"""studies/analysis.ipynb (the notebook the package ships, ``mowr-jax notebook``) runs
headless on a small result table and draws its plots."""

from __future__ import annotations

import nbclient  # the test extra installs nbformat, nbclient and ipykernel
import nbformat

from mowr_jax.studies import notebook_path

NOTEBOOK = notebook_path()


def test_analysis_notebook_executes_on_a_small_result(tmp_path, monkeypatch):
    from mowr_jax.studies import Study, run_study

    study = Study(name="nb", description="notebook test", grid={
        "example": (2,), "controller": ("super_twisting", "smc1"),
        "scenario": ("clean", "noise")}, teams_per_cell=4, horizon=2.0, Ts=1e-3)
    out = tmp_path / "result"
    run_study(study, str(out), quiet=True)
    monkeypatch.setenv("MOWR_RESULT", str(out))
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend emits PNGs
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "16 runs of study 'nb'" in text
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) == 3  # ECDF, success per cell, trade-off
