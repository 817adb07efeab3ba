"""Video files as lazy colour-only sequences (issue 19): timestamps, lazy access, corrupt frames."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.rgbd.open import open_frame, open_sequence
from femtools.rgbd.photos import ColorFrame
from femtools.rgbd.video import VideoWarning, read_video

av = pytest.importorskip("av")

W, H, N, FPS = 96, 64, 24, 12


def _images(n=N):
    """Frames that differ from one another (a moving bar on a ramp)."""
    out = []
    for i in range(n):
        img = np.zeros((H, W, 3), np.uint8)
        img[..., 0] = np.linspace(0, 255, W)[None, :].astype(np.uint8)
        img[..., 1] = 8 * i
        img[:, (4 * i) % W: (4 * i) % W + 6, 2] = 255
        out.append(img)
    return out


def encode(path, codec="libx264", images=None, fps=FPS):
    images = _images() if images is None else images
    with av.open(str(path), "w") as c:
        s = c.add_stream(codec, rate=fps)
        s.width, s.height = images[0].shape[1], images[0].shape[0]
        s.pix_fmt = "yuvj420p" if codec == "mjpeg" else "yuv420p"
        if codec == "libx264":
            s.options = {"g": "6", "bf": "2"}  # several keyframes and B-frames: seeking and reordering
        for img in images:
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


@pytest.mark.parametrize("name,codec", [("v.mp4", "libx264"), ("v.mov", "libx264"), ("v.mkv", "mjpeg"),
                                        ("v.avi", "mjpeg")])
def test_a_video_is_a_lazy_sequence_with_timestamps(tmp_path, name, codec):
    seq = open_sequence(encode(tmp_path / name, codec))
    assert seq.numbers == tuple(range(N)) and not seq.gaps
    f = seq[5]
    assert isinstance(f, ColorFrame) and f.rgb.shape == (H, W, 3) and np.isnan(f.depth).all()
    assert f.timestamp == pytest.approx(5 / FPS, abs=1e-3)  # MKV keeps milliseconds
    assert f.color_camera.shape == (H, W) and "default field of view" in f.camera_source
    truth = _images()[5] / 255.0
    assert np.abs(f.rgb - truth).mean() < 0.05  # within codec tolerance


def test_random_and_sequential_access_give_the_same_pixels(tmp_path):
    p = encode(tmp_path / "v.mp4")
    sequential = [f.rgb for f in read_video(p)]
    seq = read_video(p)
    for i in (17, 3, 3, 23, 0, 11, 12, 6):
        assert np.array_equal(seq[i].rgb, sequential[i]), i
    assert [f.timestamp for f in seq] == pytest.approx([i / FPS for i in range(N)])


def test_opening_decodes_no_more_than_the_first_frame(tmp_path, monkeypatch):
    from femtools.rgbd import video

    p = encode(tmp_path / "v.mp4")
    calls = []
    real = video._Decoder.frame

    def counting(self, pts):
        calls.append(pts)
        return real(self, pts)

    monkeypatch.setattr(video._Decoder, "frame", counting)
    seq = read_video(p)
    assert len(calls) == 1 and len(seq) == N


def _damage(path, frame, how):
    """Damage the ``frame``-th video packet of ``path``: its payload (``"payload"``, the frame does
    not decode) or its container header (``"header"``, the demuxer loses the frame)."""
    with av.open(str(path)) as c:
        pk = [(p.pos, p.size) for p in c.demux(c.streams.video[0]) if p.size]
    data = bytearray(path.read_bytes())
    pos, size = pk[frame]
    if how == "payload":
        soi = data.find(b"\xff\xd8", pos)
        data[soi + 2: pos + size] = np.random.default_rng(0).integers(0, 256, pos + size - soi - 2,
                                                                       dtype=np.uint8).tobytes()
    else:
        data[pos - 8: pos] = bytes(8)
    path.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize("name", ["v.avi", "v.mkv"])
def test_a_corrupt_frame_warns_and_is_skipped_the_rest_decode(tmp_path, name):
    p = _damage(encode(tmp_path / name, "mjpeg"), 7, "payload")
    seq = read_video(p)
    with pytest.warns(VideoWarning, match=rf"{name}: frame 7 .* does not decode"):
        with pytest.raises(InputError, match=rf"{name}: frame 7 .*does not decode"):
            seq.frame(7)
    good = [n for n in seq.numbers if n != 7]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert [seq.frame(n).index for n in good] == good


def test_a_frame_the_container_lost_is_a_gap_with_a_warning(tmp_path):
    p = _damage(encode(tmp_path / "v.mkv", "mjpeg"), 7, "header")
    with pytest.warns(VideoWarning, match=r"v.mkv: \d frame\(s\) missing from the container \(frame 7"):
        seq = read_video(p)
    # the demuxer resynchronises at a later block: frame 7 and maybe a few after it are lost
    (a, b), = seq.gaps
    assert a == 7 and b < 12 and len(seq) == N - (b - a + 1)
    assert seq.frame(b + 1).timestamp == pytest.approx((b + 1) / FPS, abs=1e-3)


@pytest.mark.parametrize("name", ["empty.mp4", "empty.avi"])
def test_a_video_without_frames_is_refused_naming_the_file(tmp_path, name):
    p = tmp_path / name
    with av.open(str(p), "w") as c:
        s = c.add_stream("mjpeg", rate=FPS)
        s.width, s.height, s.pix_fmt = W, H, "yuvj420p"
        c.start_encoding()  # the header only: a file with a video stream and no frame
    with pytest.raises(InputError, match=f"{name}: holds no video frames"):
        open_sequence(p)


def test_a_file_that_is_not_a_video_is_refused_naming_it(tmp_path):
    p = tmp_path / "junk.mp4"
    p.write_bytes(b"\x00" * 1000)
    with pytest.raises(InputError, match="junk.mp4: not a readable video"):
        open_sequence(p)


def test_a_video_whose_frames_all_fail_to_decode_is_refused(tmp_path):
    p = encode(tmp_path / "v.avi", "mjpeg", images=_images(3))
    for i in range(3):
        _damage(p, i, "payload")
    with pytest.raises(InputError, match="v.avi: none of its 3 video frames decodes"):
        read_video(p)


def test_a_video_takes_a_camera_and_landmarks(tmp_path):
    from femtools.geometry.camera import Camera
    from femtools.rgbd.landmarks2d import LandmarkTrack, write_landmarks2d

    p = encode(tmp_path / "v.mp4")
    L = np.column_stack([np.linspace(20, 70, 68), np.linspace(10, 50, 68)])
    write_landmarks2d(tmp_path / "lm.csv", LandmarkTrack(frames=np.array([0, 3]), points=np.stack([L, L + 1]),
                                                         scheme="ibug68", source="t"))
    cam = Camera(fx=100, fy=100, cx=47.5, cy=31.5, width=W, height=H)
    f = open_frame(p, index=3, landmarks=tmp_path / "lm.csv", camera=cam)
    assert np.allclose(f.landmarks, L + 1) and f.color_camera == cam and f.camera_source == "given: a camera"


def _set_display_matrix(path, matrix):
    """Write a 3x3 display matrix (16.16 fixed point, 2.30 for the last column) into the MP4's
    first track header (``tkhd`` version 0), as a phone does for a video held upright; PyAV's
    muxer cannot write one."""
    import struct

    b = bytearray(path.read_bytes())
    i = b.find(b"tkhd")
    assert i > 0 and b[i + 4] == 0, "a version-0 tkhd box"
    b[i + 44:i + 80] = struct.pack(">9i", *matrix)
    path.write_bytes(bytes(b))


@pytest.mark.parametrize("matrix,turns", [((0, 0x10000, 0, -0x10000, 0, 0, 0, 0, 0x40000000), 3),
                                          ((0, -0x10000, 0, 0x10000, 0, 0, 0, 0, 0x40000000), 1),
                                          ((-0x10000, 0, 0, 0, -0x10000, 0, 0, 0, 0x40000000), 2)])
def test_a_phone_video_is_shown_upright(tmp_path, matrix, turns):
    """A video coded on its side with a display matrix (a phone's portrait video: FFmpeg reports
    rotation -90, and its players turn it 90 deg clockwise) is read upright: frames, size and camera."""
    from femtools.geometry.camera import Camera

    images = _images(6)
    for img in images:
        img[:12, :20] = 255  # a white corner: where it goes tells the turn
    path = encode(tmp_path / "phone.mp4", images=images)
    _set_display_matrix(path, matrix)
    seq = read_video(path)
    f = seq[2]
    want = np.rot90(images[2], turns)
    assert f.rgb8.shape == want.shape and f.rgb.shape == want.shape
    assert np.abs(f.rgb8.astype(int) - want).mean() < 12, "turned the way FFmpeg's players turn it"
    if turns % 2:
        assert f.color_camera.shape == (W, H)
        upright = Camera(fx=80.0, fy=80.0, cx=H / 2, cy=W / 2, width=H, height=W)
        assert read_video(path, camera=upright)[0].color_camera.shape == (W, H)
        coded = Camera(fx=80.0, fy=80.0, cx=W / 2, cy=H / 2, width=W, height=H)
        with pytest.raises(InputError, match="as displayed"):
            read_video(path, camera=coded)
