"""The ``register`` stage's artifact contract: its file names and :func:`read_register`.

Other stages (transfer, the pipeline) read a registration only through :func:`read_register`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import load_npy
from ..errors import InputError

__all__ = ["STEP_NAMES", "REGISTRATION_JSON", "step_files", "RegisterOutput", "read_register"]

#: Step names in pipeline order; file stems are ``step1`` .. ``step3``.
STEP_NAMES = ("landmarks", "dense", "laplacian")
#: the record every registration output has (the stage's marker)
REGISTRATION_JSON = "registration.json"


def step_files(k: int) -> dict:
    """File names of step ``k`` (1-based): ``vertices``, ``obj``, ``distance``."""
    return {"vertices": f"step{k}_vertices.npy", "obj": f"step{k}.obj", "distance": f"step{k}_distance_mm.npy"}


@dataclass(frozen=True, eq=False)
class RegisterOutput:
    """A ``femtools register`` output as read back by :func:`read_register`.

    Attributes
    ----------
    directory : Path
    meta : dict
        ``registration.json``.
    bundle_dir : Path
        The model bundle it registered, resolved against ``directory``.
    donor_vertices : int or None
        Vertex count of the donor it was registered to.
    """

    directory: Path
    meta: dict
    bundle_dir: Path | None
    donor_vertices: int | None

    def step_path(self, step: str, kind: str = "vertices") -> Path:
        """File of ``kind`` (``vertices``, ``obj``, ``distance``) of step ``step`` (a :data:`STEP_NAMES`)."""
        return self.directory / step_files(STEP_NAMES.index(step) + 1)[kind]

    @property
    def registered_path(self) -> Path:
        """The registered model mesh: the vertices after the last step."""
        return self.step_path(STEP_NAMES[-1])

    def step_vertices(self, step: str, n_vertices: int | None = None) -> np.ndarray:
        """``(n, 3) float64`` vertices after ``step`` (donor frame), validated.

        Raises
        ------
        InputError
            Missing, unreadable, wrong shape or count, or non-finite.
        """
        p = self.step_path(step)
        V = load_npy(p, missing=f"missing: run `femtools register` first (the model mesh after step '{step}')")
        if V.ndim != 2 or V.shape[1] != 3 or not np.issubdtype(V.dtype, np.number):
            raise InputError(p, f"expected (n, 3) vertices, got shape {V.shape} dtype {V.dtype}")
        if n_vertices is not None and len(V) != n_vertices:
            raise InputError(p, f"{len(V)} registered vertices but the model bundle has {n_vertices}")
        if not np.isfinite(V).all():
            raise InputError(p, "registered vertices hold NaN or infinite values")
        return V.astype(np.float64)

    def registered_vertices(self, n_vertices: int | None = None) -> np.ndarray:
        """The registered model mesh (after step 3), ``(n, 3) float64``."""
        return self.step_vertices(STEP_NAMES[-1], n_vertices)


def read_register(directory: str | os.PathLike) -> RegisterOutput:
    """Read a ``femtools register`` output's record.

    Raises
    ------
    InputError
        Naming the folder when it does not exist or holds no ``registration.json``, or the file
        when it is not the expected JSON object.
    """
    from ..stage import open_output, resolve_recorded

    d, meta = open_output(directory, REGISTRATION_JSON, "register", what="registration output")
    model = meta.get("model")
    bundle = model.get("bundle") if isinstance(model, dict) else None
    donor = meta.get("donor")
    n_donor = donor.get("n_vertices") if isinstance(donor, dict) else None
    return RegisterOutput(directory=d, meta=meta,
                          bundle_dir=resolve_recorded(d, bundle) if isinstance(bundle, str) and bundle else None,
                          donor_vertices=int(n_donor) if n_donor is not None else None)
