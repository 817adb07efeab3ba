"""The fit report's energy figure and its data (femtools.fitting.fit_report): energies cut into
rounds, each of which the solver guarantees not to rise, and never joined across rounds."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from femtools.fitting.appearance import AppearanceOptions
from femtools.fitting.fit_report import appearance_round_starts, energy_record, energy_segments

#: relative slack of "non-increasing": LM accepts a step on the cost evaluated without the Jacobian
#: and compares it with the one evaluated with it, which differ by the float32 synthesis (~1e-7)
NOISE = 1e-6


def _non_increasing(y: np.ndarray) -> bool:
    return bool(np.all(np.diff(y) <= NOISE * np.abs(y[:-1])))


def test_segments_cut_at_round_starts_and_partition_the_history():
    stage1 = [{"landmarks": 5.0, "depth": 5.0}, {"landmarks": 3.0, "depth": 3.0}, {"landmarks": 7.0, "depth": 1.0},
              {"landmarks": 2.0, "depth": 1.0}, {"landmarks": 1.5, "depth": 1.0}]
    rec = [{"level": "500", "stage1": stage1, "appearance": [4.0, 5.0, 3.0, 2.9], "photometric": None,
            "round_starts": {"stage1": [0, 2], "appearance": [0, 1, 2], "photometric": None}}]
    panels = energy_segments(rec)
    assert list(panels) == ["500: stage1", "500: lighting/albedo"]
    s1 = panels["500: stage1"]
    assert [list(x) for x, _ in s1] == [[0, 1], [2, 3, 4]]
    np.testing.assert_array_equal(np.concatenate([y for _, y in s1]), [10.0, 6.0, 8.0, 3.0, 2.5])
    assert all(_non_increasing(y) for _, y in s1)  # the rise 6 -> 8 is a new round's start, not a step
    app = panels["500: lighting/albedo"]
    assert [list(x) for x, _ in app] == [[0], [1], [2, 3]]  # lone solves, then the joint steps' line
    # a record without round starts (fit.json before them) is one segment per stage
    old = energy_segments([{k: v for k, v in rec[0].items() if k != "round_starts"}])
    assert [len(v) for v in old.values()] == [1, 1] and not _non_increasing(old["500: stage1"][0][1])


@pytest.mark.parametrize("loss, scale, starts", [("cauchy", 0.0, [0, 1, 2, 3, 4, 5]), ("cauchy", 0.05, [0]),
                                                 ("linear", 0.0, [0])])
def test_appearance_energies_compare_only_at_a_fixed_robust_scale(loss, scale, starts):
    a = SimpleNamespace(options=AppearanceOptions(loss=loss, robust_scale=scale), passes=3,
                        energy_history=tuple(range(9)))
    assert appearance_round_starts(a) == starts


@pytest.fixture(scope="module")
def fit(small_build, small_frames):
    """The default fit (stage 1 and appearance at every level, photometric at the last) of a frame."""
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit import FitOptions, fit_frame
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    fb = load_fit_build(small_build)
    frame = next(iter(read_synth_frames(small_frames).sequences[0].frames()))
    return fb, frame, fit_frame(fb, frame, FitOptions())


def test_every_round_of_a_real_fit_is_non_increasing(fit):
    _, _, r = fit
    rec = energy_record(r)
    json.dumps(rec)  # fit.json's "energies": plain JSON
    panels = energy_segments(rec)
    stages = {k.split(": ")[1] for k in panels}
    assert {"stage1", "lighting/albedo", "photometric"} <= stages
    assert any(len(segs) > 1 for k, segs in panels.items() if not k.endswith("lighting/albedo"))  # rounds ran
    for lv, rv in zip(r.levels, rec):
        for name, hist in (("stage1", rv["stage1"]), ("lighting/albedo", rv["appearance"]),
                           ("photometric", rv["photometric"])):
            if not hist:
                continue
            segs = panels[f"{lv.level}: {name}"]
            assert np.concatenate([x for x, _ in segs]).tolist() == list(range(len(hist)))
            for x, y in segs:
                # LM accepts only steps that lower the energy; the joint appearance steps likewise
                assert _non_increasing(y), (lv.level, name, x.tolist(), y.tolist())


def test_appearance_at_a_fixed_scale_never_rises(fit):
    """With ``robust_scale > 0`` every solve (a majorise-minimise step) and joint step lowers one
    energy, so the whole history is one segment and must not rise."""
    from femtools.fitting.appearance import fit_appearance
    from femtools.fitting.appearance_pixels import face_pixel_mask, pixel_samples
    from femtools.geometry.camera import Pose
    from femtools.geometry.raycast import Renderer

    fb, frame, r = fit
    level = fb.level(r.levels[-1].level)
    V = level.model.synthesize(r.alpha, r.beta)
    cast = Renderer(frame.color_camera, level.model.faces).cast(V, Pose(r.R, r.t))
    samples = pixel_samples(cast, level.model.faces, frame.rgb, mask=face_pixel_mask(level, cast))
    a = fit_appearance(samples, level.albedo, AppearanceOptions(robust_scale=0.05, tol=0.0))
    assert appearance_round_starts(a) == [0]
    assert len(a.energy_history) > 4 and _non_increasing(np.asarray(a.energy_history))


def test_energy_figure_draws_the_segments(fit):
    from femtools.fitting.fit_figures import energy_figure

    png = energy_figure(energy_segments(energy_record(fit[2])))
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
