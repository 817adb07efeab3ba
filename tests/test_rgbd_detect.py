"""The optional dlib landmark detector: a clear error without the extra, and a real face when present."""

import importlib.util

import numpy as np
import pytest

from femtools.errors import FemtoolsError, InputError
from femtools.rgbd import detect

HAVE_EXTRA = importlib.util.find_spec("dlib") is not None and importlib.util.find_spec("face_recognition_models") is not None
HAVE_SKIMAGE = importlib.util.find_spec("skimage") is not None


def test_missing_extra_raises_a_femtools_import_error_with_the_install_hint(no_dlib, monkeypatch):
    with pytest.raises(detect.DetectorNotInstalledError, match=r"femtools\[detect\]") as err:
        detect.detect_landmarks(np.zeros((8, 8, 3)))
    assert isinstance(err.value, FemtoolsError) and isinstance(err.value, ImportError)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None)
    with pytest.raises(detect.DetectorNotInstalledError, match="face-recognition-models"):
        detect.predictor_path()


@pytest.mark.skipif(not (HAVE_EXTRA and HAVE_SKIMAGE),
                    reason="needs the detect extra (pip install 'femtools[detect]') and scikit-image")
def test_astronaut_face_has_plausible_ibug68_landmarks(tmp_path):
    from PIL import Image
    from skimage import data

    img = data.astronaut()  # Eileen Collins, face roughly x 160-290, y 50-200 px
    L = detect.detect_landmarks(img)
    assert L.shape == (68, 2)
    assert ((L[:, 0] > 150) & (L[:, 0] < 300) & (L[:, 1] > 40) & (L[:, 1] < 210)).all()
    jaw_r, chin, jaw_l = L[0], L[8], L[16]
    eyes, nose_tip, mouth = L[36:48], L[30], L[48:68]
    assert jaw_r[0] < nose_tip[0] < jaw_l[0]              # image-left jaw end, nose, image-right jaw end
    assert eyes[:, 1].max() < nose_tip[1] < mouth[:, 1].min() < chin[1]  # top to bottom
    assert L[36:42, 0].mean() < L[42:48, 0].mean()        # subject's right eye on the image left
    # the folder helper: one frame with a face, one without, written as a landmark CSV
    frames = tmp_path / "frames"
    frames.mkdir()
    Image.fromarray(img).save(frames / "frame_0001.png")
    Image.fromarray(np.full((64, 64, 3), 128, np.uint8)).save(frames / "frame_0002.png")
    res = detect.detect_folder(frames, tmp_path / "lm.csv")
    assert (res.n_frames, res.n_detected, res.missing) == (2, 1, (2,))
    from femtools.rgbd.landmarks2d import read_landmarks2d

    track = read_landmarks2d(tmp_path / "lm.csv")
    assert track.scheme == "ibug68" and track.frames.tolist() == [1]
    np.testing.assert_allclose(track.points[0], L)
    with pytest.raises(InputError, match="no face found"):
        detect.detect_landmarks(np.full((64, 64, 3), 0.5))
