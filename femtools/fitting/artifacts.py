"""The ``fit`` stage's artifact contract: its file names and :func:`read_fit`.

Layout of an output (written by :func:`~femtools.fitting.fit_stage.fit_stage`)::

    OUT/fit.json          the record (marker): status, every parameter, the camera, energies per
                          stage and level, timings, the active terms, the frame's source
    OUT/parameters.npz    the parameters as arrays (keys in :data:`PARAMETER_KEYS`)
    OUT/fit.obj|.mtl|.png the fitted full-resolution mesh in the colour camera (mm), with the
                          model UVs and the albedo texture baked from the uv stage's PC maps
                          (fit.ply with per-vertex albedo when the build has no uv stage)
    OUT/fit.glb           the same as a glTF 2.0 rig (metres): expression morph targets, the fitted
                          beta as default weights, the pose, the texture (:mod:`femtools.mesh.gltf`)
    OUT/shaded.png        the fit rendered (albedo x SH lighting) in the colour camera
    OUT/qa/index.html     the report; OUT/options.json the resolved options

Other code reads an output only through :func:`read_fit`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["FIT_FILES", "FIT_JSON", "PARAMETER_KEYS", "REQUIRED_PARAMETERS", "FitOutput", "read_fit"]

FIT_FILES = {"record": "fit.json", "parameters": "parameters.npz", "mesh": "fit.obj", "mesh_ply": "fit.ply", "glb": "fit.glb",
             "shaded": "shaded.png", "options": "options.json", "report": "qa/index.html"}
#: the stage's marker
FIT_JSON = FIT_FILES["record"]
#: the arrays ``parameters.npz`` may hold: ``R (3, 3)``, ``t (3,) mm``, ``alpha (K_id,)``,
#: ``beta (K_exp,)``, ``sh (nb, 3)`` and ``albedo_coeffs (M,)`` (the last two when appearance ran)
PARAMETER_KEYS = ("R", "t", "alpha", "beta", "sh", "albedo_coeffs")
#: those every fit output has
REQUIRED_PARAMETERS = ("R", "t", "alpha", "beta")


@dataclass(frozen=True)
class FitOutput:
    """A ``femtools fit`` output as read back by :func:`read_fit`.

    Attributes
    ----------
    directory : Path
    record : dict
        ``fit.json``.
    R : (3, 3) float64
        Model-to-colour-camera rotation.
    t : (3,) float64, mm
    alpha : (K_id,) float64
    beta : (K_exp,) float64
    sh : (nb, 3) float64 or None
        SH lighting in camera axes (None when the fit had no appearance stage).
    albedo_coeffs : (M,) float64 or None
        In standard deviations.
    """

    directory: Path
    record: dict
    R: np.ndarray
    t: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    sh: np.ndarray | None
    albedo_coeffs: np.ndarray | None

    @property
    def status(self) -> str:
        """One of :data:`femtools.fitting.fit.STATUSES` (``fit.json``)."""
        return self.record["status"]


def read_fit(directory: str | os.PathLike) -> FitOutput:
    """Read and check a ``femtools fit`` output.

    Raises
    ------
    InputError
        Naming the folder when it is not a fit output, or ``parameters.npz`` when it is missing,
        unreadable or lacks one of :data:`REQUIRED_PARAMETERS`.
    """
    from ..stage import open_output

    d, rec = open_output(directory, FIT_JSON, "fit")
    p = d / FIT_FILES["parameters"]
    try:
        with np.load(p, allow_pickle=False) as z:
            arr = {k: np.array(z[k]) for k in z.files}
    except FileNotFoundError:
        raise InputError(p, "missing: the fit output is incomplete") from None
    except (OSError, ValueError) as exc:
        raise InputError(p, f"cannot be read ({exc})") from None
    for k in REQUIRED_PARAMETERS:
        if k not in arr:
            raise InputError(p, f"lacks {k}")
    return FitOutput(directory=d, record=rec, R=arr["R"], t=arr["t"], alpha=arr["alpha"], beta=arr["beta"],
                     sh=arr.get("sh"), albedo_coeffs=arr.get("albedo_coeffs"))
