"""The build-model QA report: dims, reconstruction error vs dims, mode spectra, timings."""

from __future__ import annotations

from typing import Mapping

import numpy as np

from .bilinear import BilinearModel
from .recon_qa import ReconQA

__all__ = ["build_model_report"]


def _spectrum_figure(model: BilinearModel) -> bytes:
    from ..reporting.plots import plot_lines

    series = {}
    for label, sv in (("identity (mode 2)", model.sv_id), ("expression (mode 3)", model.sv_exp)):
        if sv.size and sv[0] > 0:
            series[label] = (np.arange(1, len(sv) + 1), sv / sv[0])
    return plot_lines(series, xlabel="mode", ylabel="singular value / first", logy=True,
                      title="HOSVD mode spectra (mode 1: the average face)")


def build_model_report(
    model: BilinearModel,
    qa: ReconQA | None,
    *,
    seconds: Mapping[str, float],
    source: Mapping | None = None,
):
    """Assemble the QA :class:`femtools.reporting.report.Report` of a build.

    Parameters
    ----------
    model : BilinearModel
    qa : ReconQA or None
        Reconstruction QA (None when switched off).
    seconds : mapping of step -> wall seconds
    source : mapping or None
        How the dataset was read (the reader's ``source`` dict).

    Returns
    -------
    femtools.reporting.report.Report
    """
    from ..reporting.plots import plot_grid, plot_lines
    from ..reporting.report import Report

    info = model.build_info
    r = Report("build-model: bilinear shape model (paper II-A)")
    r.add_heading("Model")
    r.add_paragraph(
        "HOSVD of the (identities x expressions x 3n) training tensor through the eigenvectors of "
        "its mode Gram matrices; the vertex mode is not reduced and no mean is subtracted "
        "(FaceWarehouse's bilinear model), so the first modes carry the average face. "
        "Priors are the mean and standard deviation of the rows of the truncated U_id and U_exp."
    )
    r.add_table([{
        "identities": model.n_identities, "expressions": model.n_expressions,
        "vertices": model.n_vertices, "triangles": len(model.faces),
        "id dims (requested)": info.get("id_dims_requested", model.id_dims), "id dims": model.id_dims,
        "exp dims (requested)": info.get("exp_dims_requested", model.exp_dims), "exp dims": model.exp_dims,
        "clipped": info.get("clipped", False), "rank id": info.get("rank_id"), "rank exp": info.get("rank_exp"),
    }], caption="Dimensions")
    if source:
        r.add_table([{k: v for k, v in source.items() if k in ("root", "unit", "unit_factor", "unit_inferred")}],
                    caption="Dataset")

    if qa is not None:
        c = qa.chosen
        r.add_heading("Reconstruction of the training meshes")
        r.add_paragraph(
            f"Exact, over all {model.n_vertices} vertices of all {model.n_identities * model.n_expressions} "
            f"training meshes, at the model's {c.id_dims} identity / {c.exp_dims} expression dims "
            "(the paper reports about 0.25 mm mean on FaceWarehouse at 50 / 25)."
        )
        q = np.quantile(c.per_vertex_mean_mm, [0.5, 0.9, 0.99])
        r.add_table([{"mean (mm)": c.mean_mm, "RMS (mm)": c.rms_mm, "max (mm)": c.max_mm,
                      "per-vertex mean p50": q[0], "p90": q[1], "p99": q[2]}],
                    caption="Per-vertex error at the chosen dims")
        r.add_image("per_mesh_error", plot_grid(
            c.per_mesh_mean_mm, xlabel="expression", ylabel="identity", cbar_label="mean vertex error (mm)",
            annotate=c.per_mesh_mean_mm.size <= 120, title="Mean error of each training mesh"),
            caption="Mean vertex error of every training mesh at the chosen dims.")
        g = qa.grid
        if g is not None:
            where = ("all vertices" if g.vertices is None else
                     f"a seeded sample of {len(g.vertices)} of {g.n_vertices} vertices (seed {g.seed}); "
                     "the mean is an estimate, the max a lower bound of the true max")
            r.add_heading("Error versus dimensions")
            r.add_paragraph(f"Every training mesh, on {where}. Truncations are sub-blocks of the core "
                            "in the full eigenbasis.")
            r.add_image("error_grid", plot_grid(
                g.mean_mm, xticks=g.exp_grid, yticks=g.id_grid, xlabel="expression dims",
                ylabel="identity dims", cbar_label="mean vertex error (mm)", fmt="{:.2g}",
                title="Mean reconstruction error"), caption="Mean per-vertex error (mm) over all training meshes.")
            series = {f"exp {l}": (np.array(g.id_grid), g.mean_mm[:, b]) for b, l in enumerate(g.exp_grid)}
            r.add_image("error_vs_id_dims", plot_lines(
                series, xlabel="identity dims", ylabel="mean vertex error (mm)", logy=bool((g.mean_mm > 0).all()),
                title="Mean error vs identity dims, one curve per expression dims"))
            r.add_table(g.rows(), caption="Error grid (mm)")
        r.add_json("recon_qa", qa.to_json())

    r.add_heading("Mode spectra")
    r.add_image("spectra", _spectrum_figure(model), caption="Singular values of the identity and expression modes.")
    r.add_json("spectra", {"sv_id": model.sv_id, "sv_exp": model.sv_exp})
    r.add_heading("Timings")
    r.add_table([{"step": k, "seconds": float(v)} for k, v in seconds.items()], caption="Wall time")
    return r
