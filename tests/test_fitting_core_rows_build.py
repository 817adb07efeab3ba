"""The build's vertex-major core rows (pyramid ``level_<k>/core_rows.npy``, issue 19): written by
``femtools decimate``, memory-mapped by ``load_fit_build``, equal to what ``CoreRows`` computes; a
build made before them still fits; a corrupt or foreign file is refused naming it. And the
start-up of the CLI: what ``femtools --help`` and ``femtools fit --help`` import."""

from __future__ import annotations

import json
import mmap
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.fitting.core_rows import CoreRows, landmark_rows, model_rows
from femtools.pyramid.artifacts import CORE_ROWS, PYRAMID_JSON, read_pyramid

#: the small build's schedule at the frames' 160 x 120 (as tests/test_fitting_fit.py)
SCHEDULE = dict(level_schedule=("500", "2000"), image_widths=(80, 160), rounds=(3, 2), iterations_per_round=(4, 2),
                appearance_levels=("last",), photometric_levels=())


def _mapped(a: np.ndarray) -> bool:
    """Whether ``a``'s memory is a file mapping (np.load's mmap_mode)."""
    while a is not None and not isinstance(a, mmap.mmap):
        a = getattr(a, "base", None) if isinstance(a, np.ndarray) else getattr(a, "_mmap", None)
    return isinstance(a, mmap.mmap)


def _copy_build(src, dst):
    """The build at ``dst`` sharing ``src``'s files (hard links: each file replaced, never edited)."""
    shutil.copytree(src, dst, copy_function=os.link)
    return dst


def _level_dir(build, target):
    return read_pyramid(build / "pyramid").level(target).directory


def test_decimate_writes_the_rows_and_they_equal_core_rows(small_build):
    pyr = read_pyramid(small_build / "pyramid")
    assert pyr.levels
    for lvl in pyr.levels.values():
        assert lvl.has("core_rows") and (lvl.directory / CORE_ROWS).is_file()
        model = lvl.model()
        rows = lvl.core_rows(model)
        assert _mapped(rows) and not rows.flags.writeable
        computed = CoreRows(model, np.arange(model.n_vertices)).slabs  # a fresh model: from its core
        assert rows.dtype == computed.dtype == model.core.dtype and rows.shape == computed.shape
        np.testing.assert_array_equal(rows, computed)


def test_load_fit_build_maps_the_rows_and_gathers_the_same_sets(small_build):
    from femtools.fitting.build import load_fit_build

    fb = load_fit_build(small_build)
    for name, level in fb.levels.items():
        every = model_rows(level.model)
        if name == "full":  # the full model is not a pyramid level: its rows are built in memory
            assert not _mapped(every.slabs)
            continue
        assert _mapped(every.slabs)
        fresh = read_pyramid(small_build / "pyramid").level(int(name)).model()
        lm = landmark_rows(level.model, level.semantics)
        expected = CoreRows(fresh, level.semantics.landmarks)
        np.testing.assert_array_equal(lm.slabs, expected.slabs)
        np.testing.assert_array_equal(lm.mean_shape, expected.mean_shape)
        np.testing.assert_array_equal(every.mean_shape, CoreRows(fresh, np.arange(fresh.n_vertices)).mean_shape)


def _without_rows(build, dst):
    """A copy of ``build`` as made before core_rows.npy: the files gone and unlisted."""
    old = _copy_build(build, dst)
    p = old / "pyramid" / PYRAMID_JSON
    meta = json.loads(p.read_text())
    for v in meta["levels"].values():
        v["files"] = [f for f in v["files"] if f != CORE_ROWS]
        (old / "pyramid" / v["dir"] / CORE_ROWS).unlink()
    p.unlink()  # a hard link: replaced, not edited
    p.write_text(json.dumps(meta))
    return old


def test_a_build_made_before_the_rows_fits_the_same(small_build, small_frames, tmp_path):
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit import FitOptions, fit_frame
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    old = _without_rows(small_build, tmp_path / "old")
    frame = next(iter(read_synth_frames(small_frames).sequences[0].frames()))
    o = FitOptions(**SCHEDULE)
    fb_old, fb_new = load_fit_build(old), load_fit_build(small_build)
    assert not _mapped(model_rows(fb_old.level(500).model).slabs)
    a, b = fit_frame(fb_old, frame, o), fit_frame(fb_new, frame, o)
    assert a.status == b.status
    for k in ("R", "t", "alpha", "beta", "sh", "albedo_coeffs"):
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=1e-9, atol=1e-12, err_msg=k)


@pytest.mark.parametrize("damage, message", [
    ("shape", "but the level's core needs"),
    ("other", "another model's"),
    ("truncated", "is not a readable .npy array"),
])
def test_a_corrupt_or_foreign_file_is_refused_naming_it(small_build, small_frames, tmp_path, damage, message):
    from click.testing import CliRunner

    from femtools.fitting.build import load_fit_build
    from femtools_cli.main import main

    bad = _copy_build(small_build, tmp_path / "bad")
    p = _level_dir(bad, 500) / CORE_ROWS
    rows = np.load(p)
    p.unlink()
    if damage == "shape":
        np.save(p, rows[:-3])
    elif damage == "other":  # another model of the same size: its rows differ
        np.save(p, (rows * np.float32(1.5)).astype(rows.dtype))
    else:
        data = open(_level_dir(small_build, 500) / CORE_ROWS, "rb").read()
        p.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=message) as err:
        load_fit_build(bad)
    assert str(p) in str(err.value) and "femtools decimate" in str(err.value)
    frames = next(d for d in small_frames.iterdir() if d.is_dir() and (d / "color").is_dir())
    res = CliRunner().invoke(main, ["fit", str(bad), str(frames), str(tmp_path / "out")])
    assert res.exit_code == 2, res.output
    assert CORE_ROWS in res.output and message in res.output
    assert not (tmp_path / "out").exists()


def _imports_after(args) -> set:
    code = ("import sys\n"
            "from click.testing import CliRunner\n"
            "from femtools_cli.main import main\n"
            f"r = CliRunner().invoke(main, {args!r})\n"
            "assert r.exit_code == 0, r.output\n"
            "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("args", [["--help"], ["fit", "--help"], ["track", "--help"], ["batch", "--help"]])
def test_help_imports_no_plotting_rendering_or_cluster_library(args):
    heavy = {"matplotlib", "pyvista", "vtk", "open3d", "dask", "distributed"}
    assert not _imports_after(args) & heavy


def test_open3d_imports_without_its_web_viewer_until_asked():
    code = ("import sys\n"
            "import femtools, open3d\n"
            "before = sorted(m for m in ('dash', 'plotly') if m in sys.modules)\n"
            "f = open3d.visualization.draw_plotly\n"
            "go = sys.modules['open3d.visualization.draw_plotly'].go\n"  # any other attribute loads the real module
            "print(before, callable(f), f.__name__, 'plotly' in sys.modules, go.__name__)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["[]", "True", "draw_plotly", "True", "plotly.graph_objects"]
