"""Schematic drawing geometry and colours, composition, and mp4 round trips."""

from __future__ import annotations

import numpy as np
import pytest

from doppler_cli.envs.base import Schematic
from doppler_cli.envs.regions import Region, RegionSpec
from doppler_cli.envs.schematic import (
    BACKGROUND,
    REGION_ALPHA,
    REGION_PALETTE,
    ROLE_COLORS,
    WALL_COLOR,
    compose,
    draw_schematic,
    world_to_pixel,
)
from doppler_cli.envs.video import ffmpeg_exe, read_video_info, video_codec, write_video


def scene(x_down: bool) -> Schematic:
    regions = RegionSpec((
        Region("a", "box", (2.0, 8.0), half=(1.0, 1.0)),
        Region("b", "circle", (7.0, 3.0), radius=1.5),
    ))
    return Schematic(bounds=(0.0, 10.0, 0.0, 10.0), walls=[(5.0, 5.0, 0.5, 2.0)],
                     regions=regions, x_down=x_down)


def blend(color) -> np.ndarray:
    return REGION_ALPHA * np.asarray(color, float) + (1 - REGION_ALPHA) * np.asarray(BACKGROUND)


def close(pixel, color, tol=3) -> bool:
    return bool(np.abs(pixel.astype(float) - np.asarray(color, float)).max() <= tol)


def test_regions_walls_and_orientation():
    size = 200  # 20 px per unit
    img = draw_schematic(scene(True), size=size, roles={"a": "goal", "b": "avoid"})
    assert img.shape == (200, 200, 3) and img.dtype == np.uint8
    # x_down: row = 20 x, col = 20 y. Region a spans x 1..3, y 7..9 -> rows 20..60, cols
    # 140..180; sample away from its label at the centre.
    assert close(img[25, 145], blend(ROLE_COLORS["goal"]))
    assert close(img[125, 60], blend(ROLE_COLORS["avoid"]))  # circle b: (x 6.25, y 3)
    assert close(img[100, 100], WALL_COLOR)  # wall centre (5, 5)
    assert close(img[100, 62], WALL_COLOR) and close(img[100, 138], WALL_COLOR)  # y 3.1..6.9
    assert close(img[85, 50], BACKGROUND)  # x 4.25 is outside the wall (x 4.5..5.5)
    # not x_down: col = 20 x, row = 20 (10 - y): region a at cols 20..60, rows 20..60
    img2 = draw_schematic(scene(False), size=size, roles={"a": "goal", "b": "avoid"})
    assert close(img2[25, 25], blend(ROLE_COLORS["goal"]))
    assert close(img2[100, 100], WALL_COLOR)
    # the wall spans x 4.5..5.5 (cols 90..110) and y 3..7 (rows 60..140)
    assert close(img2[100, 92], WALL_COLOR) and close(img2[100, 86], BACKGROUND)
    assert close(img2[65, 100], WALL_COLOR) and close(img2[55, 100], BACKGROUND)


def test_default_palette_and_neutral_roles():
    img = draw_schematic(scene(True), size=200)
    assert close(img[25, 145], blend(REGION_PALETTE[0]))
    img = draw_schematic(scene(True), size=200, roles={"b": "next"})
    assert close(img[25, 145], blend(ROLE_COLORS["neutral"]))
    with pytest.raises(ValueError):
        draw_schematic(scene(True), roles={"a": "bogus"})


def test_trajectories_points_title_highlight():
    base = draw_schematic(scene(True), size=200)
    traj = np.array([[1.0, 1.0], [1.0, 4.0], [3.0, 4.0]])
    img = draw_schematic(scene(True), size=200, trajectories=[(traj, (0, 0, 255))],
                         points=[((9.0, 9.0), (255, 0, 0))], highlight="a")
    blue = (img[:, :, 2] > 200) & (img[:, :, 0] < 60) & (img[:, :, 1] < 60)
    # along the first segment, x = 1 (row 20), y from 1 to 4 (cols 20..80)
    assert blue[18:23, 30:70].any(axis=0).all()
    red = (img[:, :, 0] > 200) & (img[:, :, 1] < 60) & (img[:, :, 2] < 60)
    assert red[170:190, 170:190].any()
    assert not np.array_equal(base[18:62, 138:182], img[18:62, 138:182])  # highlight outline
    # (K, 4) observations are accepted: position dims are taken from the region spec
    obs = np.column_stack([traj, np.zeros((3, 2))])
    np.testing.assert_array_equal(
        draw_schematic(scene(True), size=200, trajectories=[(obs, (0, 0, 255))]),
        draw_schematic(scene(True), size=200, trajectories=[(traj, (0, 0, 255))]))
    titled = draw_schematic(scene(True), size=200, title="~p0 U (p1 & F p2)\nprogress: 1/2")
    assert titled.shape[0] > 200 and titled.shape[1] == 200
    np.testing.assert_array_equal(titled[-200:], base)


def test_polygons_are_rgb_per_contract():
    sch = scene(False)
    tri = np.array([[6.0, 6.0], [9.0, 6.0], [9.0, 9.0]])
    sch.polygons.append(("goal", tri, (255, 0, 0), True))  # RGB red
    img = draw_schematic(sch, size=200)
    px = img[200 - int(7 * 20), int(8.5 * 20)].astype(int)  # inside the triangle
    assert px[0] > px[2] + 60  # drawn red


def test_y_down_puts_small_y_at_the_top():
    sch = scene(False)
    sch.y_down = True
    up = world_to_pixel(sch, np.array([[5.0, 1.0], [5.0, 9.0]]), 200)
    assert up[0, 1] < up[1, 1]  # y grows downwards
    sch.y_down = False
    down = world_to_pixel(sch, np.array([[5.0, 1.0], [5.0, 9.0]]), 200)
    assert down[0, 1] > down[1, 1]


def test_compose_side_by_side():
    a = np.zeros((100, 80, 3), np.uint8)
    b = np.full((50, 50, 3), 200, np.uint8)
    c = np.full((100, 30), 7, np.uint8)
    out = compose([a, b, c], gap=4)
    assert out.shape == (100, 80 + 4 + 100 + 4 + 30, 3)
    assert (out[:, :80] == 0).all() and (out[:, 84:184] == 200).all()
    assert (out[:, -30:] == 7).all()
    assert compose([a, b], height=50).shape == (50, 40 + 4 + 50, 3)
    with pytest.raises(ValueError):
        compose([])


def frames(n, w, h):
    rng = np.random.default_rng(0)
    for k in range(n):
        f = np.zeros((h, w, 3), np.uint8)
        f[:, : (k * 7) % w] = rng.integers(0, 255, 3)
        yield f


def test_video_round_trip(tmp_path):
    out = tmp_path / "sub" / "v.mp4"
    assert write_video(out, frames(25, 64, 48), fps=20) == 25
    assert read_video_info(out) == (25, 64, 48, pytest.approx(20.0))
    assert [p.name for p in out.parent.iterdir()] == ["v.mp4"]  # no temp file left
    # replaced atomically; odd sizes are padded to even
    assert write_video(out, frames(3, 33, 21), fps=10) == 3
    assert read_video_info(out) == (3, 34, 22, pytest.approx(10.0))


def _boxes(data: bytes) -> dict[str, bytes]:
    """The top-level ISO-BMFF boxes of an mp4 (size, type, payload), by type."""
    out, i = {}, 0
    while i + 8 <= len(data):
        size, kind = int.from_bytes(data[i:i + 4], "big"), data[i + 4:i + 8].decode("latin-1")
        if size == 1:
            size = int.from_bytes(data[i + 8:i + 16], "big")
        out[kind] = data[i + 8:i + size]
        i += size
    return out


def test_videos_are_h264_that_browsers_play(tmp_path):
    """H.264 in yuv420p (what browsers decode), found two independent ways: ffmpeg's description
    of the stream, and the sample entry 'avc1' in the file's own boxes (MPEG-4 Part 2 would be
    'mp4v'); the index ('moov') comes before the data ('mdat') so playback starts early."""
    import subprocess

    out = tmp_path / "v.mp4"
    write_video(out, frames(10, 33, 21), fps=10)
    assert video_codec(out) == "h264"
    info = subprocess.run([ffmpeg_exe(), "-hide_banner", "-i", str(out)], capture_output=True,
                          text=True).stderr
    assert "Video: h264" in info and "yuv420p" in info and "34x22" in info
    data = out.read_bytes()
    boxes = _boxes(data)
    assert list(boxes).index("moov") < list(boxes).index("mdat")
    assert b"avc1" in boxes["moov"] and b"mp4v" not in boxes["moov"]
    # Deterministic: the same frames give the same bytes.
    again = tmp_path / "again.mp4"
    write_video(again, frames(10, 33, 21), fps=10)
    assert again.read_bytes() == data


def test_video_refuses_empty_and_mixed(tmp_path):
    out = tmp_path / "v.mp4"
    with pytest.raises(ValueError):
        write_video(out, [])
    assert not out.exists()
    write_video(out, frames(2, 32, 32))
    before = out.read_bytes()

    def mixed():
        yield np.zeros((32, 32, 3), np.uint8)
        yield np.zeros((16, 32, 3), np.uint8)

    with pytest.raises(ValueError):
        write_video(out, mixed())
    assert out.read_bytes() == before  # the old video survives a failed write
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]
    with pytest.raises(ValueError):
        write_video(out, [np.zeros((8, 8), np.uint8)])
