"""The appearance fit's data: the hit pixels of a render paired with an image, and per-vertex
fields (albedo mean, albedo basis rows, shading) carried to those pixels (paper III-A).

A :class:`~femtools.geometry.raycast.RenderResult` lists, for every pixel that sees the mesh, the
visible triangle ``F[hit_face]`` and the barycentric weights ``hit_bary`` of its three corners.
Every per-vertex quantity ``X (n, d)`` is carried to the pixels by the same sparse ``(k, n)``
matrix ``S`` with three weights per row, ``X_pixels = S @ X``; it is formed once per cast
(:class:`Barycentric`) and applied by scipy's sparse product, so even the albedo basis
(``M = 40`` columns per channel at ~10K pixels) is interpolated without Python loops.

Sample path
-----------
Every lighting and albedo fit (the fit's stages 3-4, the tracker's identity frames and keyframes)
takes its pixels by :func:`face_samples`: the fitted mesh ray-cast in the colour camera, the hits
on the face region (:func:`face_hits`), less those the measured depth shows covered
(:func:`drop_covered`), at most ``max_pixels`` of them evenly spread (:func:`even_subset`). The
photometric stage's samples (:func:`~.photometric_samples.color_samples`) apply the same three rules.

Image formation (``shading``)
-----------------------------
``"vertex"`` (the default, and what :meth:`~femtools.geometry.raycast.Renderer.render` and
``femtools synth-frames`` draw): the colour is shaded at the vertices and interpolated over the
triangle (Gouraud)::

    colour_i = sum_j b_ij  a(v_ij) * E(n(v_ij))          E(n) = sum_k l_k Y_k(n)   (geometry.sh)

``"pixel"``: the albedo is interpolated and shaded with the interpolated hit normal::

    colour_i = (sum_j b_ij a(v_ij)) * E(n_i)

Both are linear in the lighting ``l`` for a fixed albedo and linear in the albedo for a fixed
lighting, so each half of the appearance fit is a linear least-squares problem. The first
reproduces the renderer exactly (the fit of a noise-free render is exact); the second is what a
fitter without the triangle corners would do, and differs from a Gouraud render by the
curvature of the shading across a triangle (measured in ``benchmarks/bench_fit_appearance.py``).

Albedo rows
-----------
The albedo model is ``a = mean + basis diag(std) c`` with ``c ~ N(0, I)``
(:class:`femtools.transfer.albedo.AlbedoModel`; ``basis (3n, M)`` in ``r0, g0, b0, r1, ...``
order). The pixel rows returned here are of the **scaled** basis ``basis diag(std)``, in the
same RGB-interleaved order over the pixels, so ``albedo_pixels = mean_pixels + rows @ c`` in
the coefficients' own units. A pyramid level's albedo model holds rows of the full one, so the
coefficients mean the same at every level.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..arrays import readonly_copy, readonly_view
from ..errors import InputError, NoDataError

__all__ = ["SHADINGS", "Barycentric", "PixelSamples", "pixel_samples", "face_samples", "face_pixel_mask", "face_hits",
           "drop_covered", "even_subset", "interpolate_at_hits", "albedo_at_hits", "albedo_model_arrays"]

#: Image-formation models of the appearance fit (module docstring).
SHADINGS = ("vertex", "pixel")


def _finite(a, name: str, shape_tail: tuple, dtype=np.float64) -> np.ndarray:
    a = np.asarray(a, dtype=dtype)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        want = "(k" + "".join(f", {s}" for s in shape_tail) + ")"
        raise InputError(name, f"expected shape {want}, got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(name, "contains NaN or infinite values")
    return a


def albedo_model_arrays(model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(mean (n, 3) float64, basis (3n, M) float32, std (M,) float64)`` of an albedo model.

    Parameters
    ----------
    model : AlbedoModel or tuple
        A :class:`~femtools.transfer.albedo.AlbedoModel` (full model or a pyramid level's), or a
        ``(mean, basis, std)`` tuple with the same meaning.
    """
    if isinstance(model, tuple):
        if len(model) != 3:
            raise InputError("albedo model", f"expected (mean, basis, std), got a tuple of {len(model)}")
        mean, basis, std = model
    else:
        try:
            mean, basis, std = model.mean, model.basis, model.std
        except AttributeError:
            raise InputError("albedo model", f"expected an AlbedoModel or (mean, basis, std), "
                                             f"got {type(model).__name__}") from None
    mean = _finite(mean, "albedo mean", (3,))
    basis = np.asarray(basis)
    if basis.ndim != 2 or basis.shape[0] != 3 * mean.shape[0]:
        raise InputError("albedo basis", f"expected (3n={3 * mean.shape[0]}, M), got {basis.shape}")
    std = np.asarray(std, dtype=np.float64)
    if std.shape != (basis.shape[1],) or not np.isfinite(std).all() or (std < 0).any():
        raise InputError("albedo std", f"expected ({basis.shape[1]},) finite values >= 0, got shape {std.shape}")
    return mean, basis, std


class Barycentric:
    """The sparse map from vertex values to hit-pixel values of one cast (set up once).

    Only the vertices some pixel touches take part (``vertices``), so per-vertex fields are
    gathered (and, for the albedo basis, converted to float64) on that subset alone.

    Parameters
    ----------
    corners : (k, 3) int64
        Vertex ids ``F[hit_face]`` of each hit pixel's triangle.
    bary : (k, 3) float64
        Their barycentric weights.
    n_vertices : int
        Vertex count of the mesh (the row count of the fields to interpolate).

    Attributes
    ----------
    vertices : (u,) int64
        Sorted ids of the vertices the pixels touch.
    local : (k, 3) int64
        ``corners`` as positions in ``vertices``.
    S : scipy.sparse.csr_matrix (k, u)
        ``S[i, local[i, j]] = bary[i, j]``.
    """

    def __init__(self, corners: np.ndarray, bary: np.ndarray, n_vertices: int):
        from scipy.sparse import csr_matrix

        corners = np.asarray(corners, dtype=np.int64)
        bary = _finite(bary, "hit_bary", (3,))
        if corners.shape != bary.shape:
            raise InputError("hit_face", f"corners {corners.shape} do not match the barycentrics {bary.shape}")
        if corners.size and (corners.min() < 0 or corners.max() >= n_vertices):
            raise InputError("F", f"triangle corners index outside the {n_vertices} vertices")
        self.n_vertices = int(n_vertices)
        self.vertices, inv = np.unique(corners, return_inverse=True)
        self.local = inv.reshape(corners.shape)
        k = corners.shape[0]
        # duplicate (row, column) pairs of a degenerate triangle are summed by csr_matrix
        self.S = csr_matrix((bary.ravel(), (np.repeat(np.arange(k), 3), self.local.ravel())),
                            shape=(k, len(self.vertices)))

    @property
    def n_pixels(self) -> int:
        return int(self.S.shape[0])

    def __call__(self, values: np.ndarray, *, local: bool = False) -> np.ndarray:
        """Interpolate per-vertex ``values (n, ...)`` (or ``(u, ...)`` already restricted to
        :attr:`vertices` when ``local``) to the pixels: ``(k, ...)``, float64."""
        X = np.asarray(values)
        rows = len(self.vertices) if local else self.n_vertices
        if X.ndim == 0 or X.shape[0] != rows:
            raise InputError("values", f"expected {rows} rows (one per {'touched ' if local else ''}vertex), "
                                       f"got shape {X.shape}")
        if not local:
            X = X[self.vertices]
        tail = X.shape[1:]
        out = self.S @ np.asarray(X, dtype=np.float64).reshape(len(self.vertices), -1)
        return np.asarray(out).reshape((self.n_pixels,) + tail)


def _corners(render, F) -> np.ndarray:
    F = np.asarray(F)
    if F.ndim != 2 or F.shape[1] != 3 or not np.issubdtype(F.dtype, np.integer):
        raise InputError("F", f"expected an integer (m, 3) face array, got {F.dtype} {F.shape}")
    f = np.asarray(render.hit_face, dtype=np.int64)
    if f.size and (f.min() < 0 or f.max() >= F.shape[0]):
        raise InputError("hit_face", f"hit triangles index outside the {F.shape[0]} faces: the render "
                                     "was made with another face array")
    return F[f].astype(np.int64)


def interpolate_at_hits(render, F: np.ndarray, values: np.ndarray) -> np.ndarray:
    """A per-vertex field at each hit pixel of a render (barycentric interpolation).

    Parameters
    ----------
    render : RenderResult
        ``hit_face (k,)`` and ``hit_bary (k, 3)`` are used.
    F : (m, 3) int64
        The faces the render was made with.
    values : (n, ...) float
        One row per vertex (albedo ``(n, 3)``, basis rows ``(n, 3, M)``, ...).

    Returns
    -------
    (k, ...) float64
        ``sum_j hit_bary[i, j] values[F[hit_face[i], j]]``.
    """
    X = np.asarray(values)
    return Barycentric(_corners(render, F), render.hit_bary, X.shape[0] if X.ndim else 0)(X)


def albedo_at_hits(render, F: np.ndarray, model) -> tuple[np.ndarray, np.ndarray]:
    """The albedo model's mean and scaled basis rows at each hit pixel of a render.

    Parameters
    ----------
    render : RenderResult
    F : (m, 3) int64
    model : AlbedoModel or (mean, basis, std)
        On the rendered mesh's vertices (a pyramid level's model for a level's mesh).

    Returns
    -------
    mean : (k, 3) float64
        Interpolated mean albedo.
    rows : (3k, M) float64
        Interpolated rows of ``basis diag(std)``, pixel-major and RGB-interleaved, so the albedo
        at the pixels is ``mean.ravel() + rows @ c`` for coefficients ``c`` in standard deviations.
    """
    mean, basis, std = albedo_model_arrays(model)
    bc = Barycentric(_corners(render, F), render.hit_bary, mean.shape[0])
    return bc(mean), _scaled_rows(bc, basis, std)


def _local_basis(bc: Barycentric, basis: np.ndarray, std: np.ndarray) -> np.ndarray:
    """``basis diag(std)`` on the touched vertices, ``(u, 3, M)`` float64."""
    M = basis.shape[1]
    return basis.reshape(-1, 3, M)[bc.vertices].astype(np.float64) * std


def _scaled_rows(bc: Barycentric, basis, std, local_basis=None) -> np.ndarray:
    B = _local_basis(bc, basis, std) if local_basis is None else local_basis
    return bc(B, local=True).reshape(3 * bc.n_pixels, B.shape[2])


@dataclass(frozen=True, eq=False)
class PixelSamples:
    """The pixels an appearance fit uses: observed colours and the geometry that shades them.

    Build with :func:`pixel_samples` (or :meth:`from_render`). Arrays are read-only.

    Attributes
    ----------
    pixels : (k,) int64
        Flat (row-major) image index of each pixel.
    colors : (k, 3) float64, [0, 1]
        Observed RGB.
    corners : (k, 3) int64
        Vertex ids of the visible triangle.
    bary : (k, 3) float64
        Barycentric weights of ``corners``.
    normals : (k, 3) float64
        Interpolated unit normal at the hit, camera axes (the ``"pixel"`` shading's normal).
    vertex_normals : (n, 3) float64
        Unit vertex normals of the posed mesh, camera axes (the ``"vertex"`` shading's).
    weights : (k,) float64 >= 0
        Fixed per-pixel weights (a confidence or mask from the caller; 1 by default). The
        robust weights of a fit multiply these.
    shading : str
        ``"vertex"`` or ``"pixel"`` (module docstring).
    image_shape : (int, int)
        ``(h, w)`` of the image.
    """

    pixels: np.ndarray
    colors: np.ndarray
    corners: np.ndarray
    bary: np.ndarray
    normals: np.ndarray
    vertex_normals: np.ndarray
    weights: np.ndarray
    shading: str = "vertex"
    image_shape: tuple = (0, 0)

    def __post_init__(self):
        if self.shading not in SHADINGS:
            raise InputError("shading", f"{self.shading!r} is not one of {SHADINGS}")
        k = len(np.asarray(self.pixels))
        if k == 0:
            raise NoDataError("pixels", "no visible pixels: the mesh is outside the image, or every hit "
                                       "was masked out")
        for name, tail in (("colors", (3,)), ("corners", (3,)), ("bary", (3,)), ("normals", (3,)),
                           ("weights", ())):
            a = np.asarray(getattr(self, name))
            if a.shape != (k,) + tail:
                raise InputError(name, f"expected shape {(k,) + tail} (one row per pixel), got {a.shape}")
        for name in ("pixels", "colors", "corners", "bary", "normals", "vertex_normals", "weights"):
            object.__setattr__(self, name, readonly_view(getattr(self, name)))

    @property
    def n_pixels(self) -> int:
        return int(self.pixels.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.vertex_normals.shape[0])

    @cached_property
    def barycentric(self) -> Barycentric:
        """The vertex-to-pixel map (built on first use, then kept)."""
        return Barycentric(self.corners, self.bary, self.n_vertices)

    @classmethod
    def from_render(cls, render, F, image, **kwargs) -> "PixelSamples":
        """Same as :func:`pixel_samples`."""
        return pixel_samples(render, F, image, **kwargs)

    def interpolate(self, values: np.ndarray) -> np.ndarray:
        """A per-vertex field ``(n, ...)`` at the pixels, ``(k, ...)`` float64."""
        return self.barycentric(values)

    def albedo_at_pixels(self, model) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``(k, 3)`` and scaled basis rows ``(3k, M)`` at the pixels (:func:`albedo_at_hits`)."""
        mean, basis, std = albedo_model_arrays(model)
        self._check_rows(mean, "albedo mean")
        return self.barycentric(mean), _scaled_rows(self.barycentric, basis, std)

    def _check_rows(self, a: np.ndarray, name: str) -> None:
        if a.shape[0] != self.n_vertices:
            raise InputError(name, f"{a.shape[0]} rows but the render's mesh has {self.n_vertices} vertices")

    # ----------------------------------------------------------- linear designs
    def lighting_design(self, albedo: np.ndarray, order: int, *, local: bool = False) -> np.ndarray:
        """Design of the colour in the lighting for a per-vertex albedo.

        Parameters
        ----------
        albedo : (n, 3) float64
            Per-vertex RGB albedo (``(u, 3)`` on :attr:`Barycentric.vertices` when ``local``).
        order : {1, 2}
        local : bool

        Returns
        -------
        (k, 3, nb) float64
            ``G`` with ``colour[i, c] = G[i, c] @ l[:, c]`` (module docstring, ``shading``).
        """
        from ..geometry import sh

        a = _finite(albedo, "albedo", (3,))
        bc = self.barycentric
        if local:
            if a.shape[0] != len(bc.vertices):
                raise InputError("albedo", f"{a.shape[0]} rows but {len(bc.vertices)} touched vertices")
        else:
            self._check_rows(a, "albedo")
            a = a[bc.vertices]
        if self.shading == "vertex":
            Y = sh.sh_basis(self.vertex_normals[bc.vertices], order)
            return bc(a[:, :, None] * Y[:, None, :], local=True)
        return bc(a, local=True)[:, :, None] * sh.sh_basis(self.normals, order)[:, None, :]

    def albedo_design(self, coeffs: np.ndarray, mean: np.ndarray, local_basis: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Design of the colour in the albedo coefficients for a fixed lighting.

        Parameters
        ----------
        coeffs : (nb, 3) float64
            SH lighting (:mod:`femtools.geometry.sh`).
        mean : (n, 3) float64
            Mean albedo.
        local_basis : (u, 3, M) float64
            ``basis diag(std)`` on :attr:`Barycentric.vertices` (:meth:`local_basis`).

        Returns
        -------
        offset : (k, 3) float64
            Colour of the mean albedo.
        A : (3k, M) float64
            ``colour.ravel() = offset.ravel() + A @ c``.
        """
        from ..geometry import sh

        bc = self.barycentric
        M = local_basis.shape[2]
        if self.shading == "vertex":
            E = sh.irradiance(self.vertex_normals[bc.vertices], coeffs)  # (u, 3)
            offset = bc(E * mean[bc.vertices], local=True)
            A = bc(local_basis * E[:, :, None], local=True)
        else:
            E = sh.irradiance(self.normals, coeffs)  # (k, 3)
            offset = E * bc(mean[bc.vertices], local=True)
            A = bc(local_basis, local=True) * E[:, :, None]
        return offset, A.reshape(3 * self.n_pixels, M)

    def local_basis(self, basis: np.ndarray, std: np.ndarray) -> np.ndarray:
        """``basis diag(std)`` restricted to the touched vertices, ``(u, 3, M)`` float64 (the
        part of the model :meth:`albedo_design` reads; form it once per fit)."""
        if basis.shape[0] != 3 * self.n_vertices:
            raise InputError("albedo basis", f"{basis.shape[0]} rows but the render's mesh has "
                                             f"{self.n_vertices} vertices (3n = {3 * self.n_vertices})")
        return _local_basis(self.barycentric, basis, std)


def face_pixel_mask(level, render) -> np.ndarray:
    """Pixels whose visible triangle lies in the face region (all its corners): skin, not hair or
    neck. The appearance stages' pixels (the fit's and the tracker's), and those of the fit
    report's depth residual.

    Parameters
    ----------
    level : femtools.fitting.build.FitLevel
        Its ``model.faces`` and ``face_region`` ``(n,) bool``.
    render : femtools.geometry.raycast.RenderResult

    Returns
    -------
    (h, w) bool
    """
    return _hit_image(render, face_hits(render, level.model.faces, level.face_region))


def _hit_image(render, values: np.ndarray) -> np.ndarray:
    """``(h, w) bool`` of a render's camera, ``values (k,)`` at its hit pixels, False elsewhere."""
    h, w = render.camera.shape
    m = np.zeros(h * w, bool)
    m[np.asarray(render.pixels, np.int64)] = values
    return m.reshape(h, w)


def face_hits(render, F: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Which hits of a render see the face region: ``(k,) bool``, true where all three corners of
    the visible triangle ``F[hit_face]`` are in ``region (n,) bool`` (a triangle straddling the
    hairline or the neck is left out whole)."""
    return np.asarray(region, bool)[np.asarray(F)[np.asarray(render.hit_face, np.int64)]].all(axis=1)


def drop_covered(keep: np.ndarray, X: np.ndarray, covered, *, min_kept: int = 0) -> np.ndarray:
    """``keep (k,) bool`` less the points that ``covered`` marks as hidden by an occluder.

    Parameters
    ----------
    keep : (k,) bool
        The candidates.
    X : (k, 3) float64, mm
        Their surface points in the colour camera; ``covered`` sees only the candidates' rows.
    covered : callable ``(X (j, 3) mm) -> (j,) bool`` or None
        E.g. ``lambda X: depth_map.in_front(X, 10.0)`` (:meth:`~.association.DepthMap.in_front`:
        the measured depth lies in front of the model). None: ``keep`` unchanged.
    min_kept : int
        When fewer than this many candidates would be left, ``keep`` is returned unchanged: the
        face nearly all covered, or a fit still far behind the depth, would leave too few pixels
        for the lighting, and the fits' robust losses deal with the occluder instead.

    Returns
    -------
    (k,) bool
        A new array.
    """
    out = np.array(keep, dtype=bool)
    if covered is None or not out.any():
        return out
    cand = np.flatnonzero(out)
    out[cand[np.asarray(covered(np.asarray(X)[cand]), bool)]] = False
    return out if out.sum() >= min_kept else np.array(keep, dtype=bool)


def even_subset(n: int, k: int) -> np.ndarray:
    """Positions of at most ``k`` of ``n`` items spread evenly over them, first and last included:
    ``(j,) int64``, sorted, ``j <= min(k, n)``."""
    return np.unique(np.linspace(0, n - 1, int(k)).round().astype(np.int64))


def pixel_samples(render, F: np.ndarray, image: np.ndarray, *, mask: np.ndarray | None = None,
                  weights: np.ndarray | None = None, min_view_cos: float = 0.0,
                  shading: str = "vertex", max_pixels: int | None = None) -> PixelSamples:
    """Pair the hit pixels of a render (the model's visible surface) with an observed image.

    Parameters
    ----------
    render : RenderResult
        From :meth:`Renderer.cast` or :meth:`Renderer.render` of the mesh at the fitted pose and
        shape; its occlusion test decides which triangle each pixel sees.
    F : (m, 3) int64
        The faces the render was made with.
    image : (h, w, 3) float, [0, 1]
        Observed RGB (``Frame.rgb``), the size of the render's camera.
    mask : (h, w) bool, optional
        Pixels that may be used (e.g. skin, or not covered by a known occluder); all by default.
    weights : (h, w) float >= 0, optional
        Fixed per-pixel confidence; 1 by default.
    min_view_cos : float
        Drop hits whose normal makes ``cos < min_view_cos`` with the direction to the camera.
        The default 0 drops only back-facing hits (the inside of an open mesh seen through a
        hole); a larger value also drops grazing pixels, whose colour mixes in the background
        on a real camera.
    shading : {"vertex", "pixel"}
        Image-formation model of the fits that use these samples (module docstring).
    max_pixels : int, optional
        Keep at most this many pixels, evenly spread over the hit list (row-major), when there
        are more: the albedo solve's cost grows with the pixel count, and at 640x480 the face has
        about two pixels per visible vertex of the full model, whose colours a Gouraud-shaded
        image interpolates (``benchmarks/bench_fit_appearance.py`` measures what it costs).

    Returns
    -------
    PixelSamples

    Raises
    ------
    InputError
        Mismatched shapes, non-finite colours, or no pixel left.
    """
    h, w = render.camera.shape
    img = np.asarray(image, dtype=np.float64)
    if img.shape != (h, w, 3):
        raise InputError("image", f"expected ({h}, {w}, 3) (the render's camera), got {img.shape}")
    corners = _corners(render, F)
    pixels = np.asarray(render.pixels, dtype=np.int64)
    normals = np.asarray(render.hit_normal, dtype=np.float64)
    rows, cols = np.divmod(pixels, w)
    cam = render.camera
    rays = np.column_stack([(cols - cam.cx) / cam.fx, (rows - cam.cy) / cam.fy, np.ones(len(pixels))])
    cos = -np.einsum("ij,ij->i", normals, rays) / np.linalg.norm(rays, axis=1)
    keep = cos >= float(min_view_cos)
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != (h, w):
            raise InputError("mask", f"expected ({h}, {w}), got {m.shape}")
        keep &= m.astype(bool).reshape(-1)[pixels]
    wts = np.ones(len(pixels))
    if weights is not None:
        wi = np.asarray(weights, dtype=np.float64)
        if wi.shape != (h, w):
            raise InputError("weights", f"expected ({h}, {w}), got {wi.shape}")
        wts = wi.reshape(-1)[pixels]
        if not np.isfinite(wts).all() or (wts < 0).any():
            raise InputError("weights", "must be finite and >= 0 at the hit pixels")
        keep &= wts > 0
    if max_pixels is not None:
        if int(max_pixels) < 1:
            raise InputError("max_pixels", f"must be >= 1, got {max_pixels!r}")
        idx = np.flatnonzero(keep)
        if len(idx) > max_pixels:
            keep = np.zeros_like(keep)
            keep[idx[even_subset(len(idx), max_pixels)]] = True
    colors = img.reshape(-1, 3)[pixels[keep]]
    if not np.isfinite(colors).all():
        raise InputError("image", "contains NaN or infinite values at the hit pixels")
    return PixelSamples(pixels=readonly_copy(pixels[keep]), colors=colors, corners=corners[keep],
                        bary=np.asarray(render.hit_bary, dtype=np.float64)[keep], normals=normals[keep],
                        vertex_normals=np.asarray(render.vertex_normals, dtype=np.float64),
                        weights=wts[keep], shading=shading, image_shape=(h, w))


def face_samples(level, frame, R, t, alpha, beta, appearance, *, occlusion_mm: float, max_pixels: int | None,
                 min_view_cos: float = 0.2) -> PixelSamples:
    """The pixels of the lighting and albedo fits on one frame: the fitted mesh ray-cast in the colour
    camera, its face-region hits (:func:`face_hits`) less those an occluder covers
    (:func:`drop_covered` with the frame's depth), paired with the RGB (:func:`pixel_samples`).

    Parameters
    ----------
    level : femtools.fitting.build.FitLevel
        Its model, faces and ``face_region``.
    frame : Frame
        ``rgb``, ``depth`` (all NaN: no occlusion test) and the cameras.
    R : (3, 3) float64
        Model-to-colour-camera rotation.
    t : (3,) float64, mm
    alpha : (K_id,) float64
    beta : (K_exp,) float64
    appearance : AppearanceOptions
        ``shading`` of the samples, and ``order``: the occlusion test is skipped when it would
        leave fewer than ``max(100, 10 (order + 1)^2)`` pixels (ten per lighting coefficient).
    occlusion_mm : float
        Leave out a face pixel whose measured depth lies more than this in front of the model
        (:meth:`~.association.DepthMap.in_front`); 0: no test.
    max_pixels : int or None
        At most this many pixels, evenly spread (:func:`pixel_samples`); None: all.
    min_view_cos : float
        Leave out grazing pixels (:func:`pixel_samples`), whose colour mixes in the background.

    Returns
    -------
    PixelSamples

    Raises
    ------
    NoDataError
        No face pixel left (the mesh outside the image).
    """
    from ..geometry.camera import Pose
    from ..geometry.raycast import Renderer
    from ..geometry.sh import n_bands

    F = level.faces
    render = Renderer(frame.color_camera, F).cast(level.model.synthesize(alpha, beta), Pose(R, t))
    keep = face_hits(render, F, level.face_region)
    if occlusion_mm > 0 and np.isfinite(frame.depth).any():
        from .association import DepthMap

        dmap = DepthMap.from_frame(frame)
        keep = drop_covered(keep, render.hit_points, lambda X: dmap.in_front(X, occlusion_mm),
                            min_kept=max(100, 10 * n_bands(appearance.order)))
    return pixel_samples(render, F, frame.rgb, mask=_hit_image(render, keep), min_view_cos=min_view_cos,
                         shading=appearance.shading, max_pixels=max_pixels)
