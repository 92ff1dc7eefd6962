"""Front camera: pinhole geometry by hand, determinism, occlusion, sides, clipping behind the camera.

Convention under test: ``d > 0`` is to the LEFT of the centreline, ``mu`` is the heading relative to the road
tangent, counter-clockwise positive; image columns grow to the right, rows downwards.
"""

import math

import numpy as np
import pytest

from examples.vehicle.camera.appearance import Randomization, sample_appearance
from examples.vehicle.camera.geometry import CameraConfig, clip_near, world_to_camera
from examples.vehicle.camera.renderer import Camera
from examples.vehicle.camera.scene import Scene
from examples.vehicle.sim import road as rd

NOMINAL = Camera(randomization=Randomization.none())
ROAD = rd.straight(300.0)


def _car_mask(scene: Scene, camera: Camera = NOMINAL) -> np.ndarray:
    """Pixels that change when the scene's obstacles are added to an empty road."""
    empty = Scene(scene.road, scene.ego, seed=scene.seed, frame=scene.frame)
    with_car, without = camera.render([scene, empty])
    return np.abs(with_car.astype(int) - without.astype(int)).sum(-1) > 30


@pytest.mark.parametrize("pitch", [0.0, 5.0, -3.0])
@pytest.mark.parametrize("heading", [0.0, 2.0])
def test_known_world_point_lands_on_hand_computed_pixel(pitch, heading):
    # hfov 90 deg on 200 px: fx = fy = 100 px exactly; cx = 99.5, cy = 0.5 * 80 - 0.5 = 39.5
    cfg = CameraConfig(image_size=(80, 200), hfov=90.0, principal_row=0.5, pitch=pitch, height=1.5, forward=1.0)
    assert cfg.fx == pytest.approx(100.0) and (cfg.cx, cfg.cy) == (99.5, 39.5)
    # ego at (3, 4) heading `heading`; world point 11 m ahead of the ego, 2 m to its left, 0.5 m high
    ego = (3.0, 4.0, heading)
    c, s = math.cos(heading), math.sin(heading)
    f, l, up = 11.0, 2.0, 0.5
    P = np.array([3.0 + f * c - l * s, 4.0 + f * s + l * c, up])
    # by hand: relative to the camera (1 m ahead, 1.5 m high): forward 10, left 2, up -1
    fwd, left, u = 10.0, 2.0, -1.0
    th = math.radians(pitch)
    x = -left
    y = -fwd * math.sin(th) - u * math.cos(th)
    z = fwd * math.cos(th) - u * math.sin(th)
    expected = (100.0 * x / z + 99.5, 100.0 * y / z + 39.5)
    cam = world_to_camera(P, ego, height=1.5, pitch=pitch, forward=1.0)
    np.testing.assert_allclose(cam, [x, y, z], atol=1e-12)
    np.testing.assert_allclose(cfg.project(cam[None])[0], expected, atol=1e-9)
    if pitch == 0.0:  # the simplest case, fully by hand: x = -2, y = 1, z = 10
        np.testing.assert_allclose(expected, (99.5 - 20.0, 39.5 + 10.0))


def test_horizon_row_in_a_nominal_render():
    cfg = CameraConfig(hfov=90.0, pitch=5.0)
    cam = Camera(cfg, Randomization.none())
    img = cam.render([Scene(ROAD, (50.0, 0.0, 0.0))])[0].astype(float)
    ap = sample_appearance(0, ROAD, Randomization.none())
    verge = ap.verge * 255
    col = img[: int(cfg.horizon_row()) + 10, 2]  # far left column: verge below the horizon
    ground = np.abs(col - verge).sum(-1) < 6
    first = int(np.argmax(ground))
    assert ground[first:].all()
    assert abs(first - cfg.horizon_row()) <= 1.0
    assert cfg.horizon_row() == pytest.approx(cfg.cy - cfg.fx * math.tan(math.radians(5.0)))


def test_road_edges_converge_to_the_vanishing_point():
    cfg = CameraConfig(hfov=90.0)
    cam = Camera(cfg, Randomization.none())
    img = cam.render([Scene(ROAD, (50.0, 0.0, 0.0))])[0].astype(float)
    asphalt = sample_appearance(0, ROAD, Randomization.none()).asphalt * 255
    widths = []
    for row in range(int(cfg.horizon_row()) + 3, cfg.image_size[0], 6):
        on = np.flatnonzero(np.abs(img[row] - asphalt).sum(-1) < 20)
        widths.append(on.max() - on.min())
        assert abs(0.5 * (on.max() + on.min()) - cfg.cx) <= 2.0  # centred: ego on the centreline
    assert np.all(np.diff(widths) > 0)  # the road widens towards the bottom


def test_determinism_and_batch_independence():
    cam = Camera()
    scenes = [
        Scene(rd.s_bend(), (20.0, 0.5, 0.05), [(40.0, 1.2)], seed=3, frame=0),
        Scene(rd.random_road(1), (10.0, -0.5, -0.05), [(30.0, -1.4), (45.0, 1.0)], seed=4, frame=2),
    ]
    a = cam.render(scenes)
    b = Camera().render(scenes)
    assert a.dtype == np.uint8 and a.shape == (2, 80, 200, 3)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(cam.render(scenes[1:])[0], a[1])  # independent of the batch
    other = cam.render([Scene(scenes[0].road, scenes[0].ego, scenes[0].obstacles, seed=5)])[0]
    assert np.abs(other.astype(int) - a[0]).mean() > 3  # another seed looks different


def test_frame_changes_only_the_per_frame_noise():
    rnd = Randomization(noise_std=(0.02, 0.02))
    cam = Camera(randomization=rnd)
    sc = [Scene(ROAD, (50.0, 0.0, 0.0), seed=1, frame=f) for f in (0, 1)]
    a, b = cam.render(sc).astype(int)
    diff = np.abs(a - b)
    assert diff.max() > 0 and diff.mean() < 10


def test_closer_obstacle_is_larger():
    areas = [_car_mask(Scene(ROAD, (50.0, 0.0, 0.0), [(50.0 + gap, 0.0)])).sum() for gap in (12.0, 20.0, 30.0)]
    assert areas[0] > areas[1] > areas[2] > 0


@pytest.mark.parametrize(
    "ego, obstacle, side",
    [
        ((50.0, 0.0, 0.0), (70.0, 1.5), "left"),  # d > 0 is to the left
        ((50.0, 0.0, 0.0), (70.0, -1.5), "right"),
        ((50.0, 1.5, 0.0), (70.0, 0.0), "right"),  # ego left of the centre sees a centred car on its right
        ((50.0, 0.0, 0.15), (70.0, 0.0), "right"),  # ego turned left (mu > 0) sees the car on its right
        ((50.0, 0.0, -0.15), (70.0, 0.0), "left"),
    ],
)
def test_left_right_consistent_with_d_and_mu(ego, obstacle, side):
    mask = _car_mask(Scene(ROAD, ego, [obstacle]))
    cols = np.flatnonzero(mask.any(axis=0))
    centre = 0.5 * (cols.min() + cols.max())
    cx = NOMINAL.config.cx
    assert (centre < cx - 2) if side == "left" else (centre > cx + 2)


def test_centred_obstacle_is_centred_and_on_the_road_surface():
    cfg = NOMINAL.config
    mask = _car_mask(Scene(ROAD, (50.0, 0.0, 0.0), [(70.0, 0.0)]))
    rows, cols = np.nonzero(mask)
    assert abs(0.5 * (cols.min() + cols.max()) - cfg.cx) <= 1.0
    # the bottom of the car's rear face: ground point 20 - 2.5 - 0.5 = 17 m ahead of the camera
    fwd, u, th = 17.0, -cfg.height, math.radians(cfg.pitch)
    y, z = -fwd * math.sin(th) - u * math.cos(th), fwd * math.cos(th) - u * math.sin(th)
    assert abs(rows.max() - (cfg.fx * y / z + cfg.cy)) <= 1.5
    assert rows.min() > cfg.horizon_row() - 1  # camera above the car: its top is below the horizon


def test_nearer_car_hides_the_one_behind():
    ego = (50.0, 0.0, 0.0)
    near_only = Scene(ROAD, ego, [(65.0, 0.0)])
    both = Scene(ROAD, ego, [(65.0, 0.0), (80.0, 0.0)])  # far car listed last, and ...
    both_rev = Scene(ROAD, ego, [(80.0, 0.0), (65.0, 0.0)])  # ... first: order of the list must not matter
    mask = _car_mask(near_only)
    a, b, c = NOMINAL.render([near_only, both, both_rev]).astype(int)
    inner = mask & np.roll(mask, 1, 0) & np.roll(mask, -1, 0) & np.roll(mask, 1, 1) & np.roll(mask, -1, 1)
    assert inner.sum() > 20
    np.testing.assert_array_equal(b[inner], a[inner])
    np.testing.assert_array_equal(c[inner], a[inner])  # nominal cars share one colour
    hidden = _car_mask(Scene(ROAD, ego, [(80.0, 0.0)])) & inner
    assert hidden.sum() > 5  # the far car alone would show there
    assert not np.array_equal(b, a)  # ... and it is drawn: its roof shows above the near car


def test_nothing_behind_the_camera_is_drawn():
    ego = (100.0, 0.0, 0.0)
    empty = NOMINAL.render([Scene(ROAD, ego)])[0]
    behind = NOMINAL.render([Scene(ROAD, ego, [(90.0, 0.0), (80.0, 1.5), (97.0, -1.0)])])[0]
    np.testing.assert_array_equal(behind, empty)
    # a car alongside the ego straddles the near plane: it is clipped, partly visible at the image edge
    mask = _car_mask(Scene(ROAD, ego, [(100.5, 3.2)]))
    cols = np.flatnonzero(mask.any(axis=0))
    assert cols.size and cols.min() == 0  # left edge of the image


def test_randomised_appearance_in_the_paper_ranges():
    rnd = Randomization()
    aps = [sample_appearance(seed, ROAD, rnd) for seed in range(300)]
    for name, (lo, hi) in [("gamma", (0.5, 1.5)), ("brightness", (0.5, 1.5)), ("contrast", (0.3, 1.7)),
                           ("saturation", (0.5, 1.5))]:  # fmt: skip
        v = np.array([getattr(a, name) for a in aps])
        assert lo <= v.min() and v.max() <= hi and v.max() - v.min() > 0.7 * (hi - lo)
    assert {a.weather for a in aps} == {"clear", "overcast", "snow", "fog"}
    assert all(-0.15 <= a.height <= 0.15 and -1.5 <= a.pitch <= 1.5 for a in aps)
    assert any(a.blur_sigma > 0 for a in aps) and any(a.tree_shadows for a in aps)


def test_all_weathers_render_finite_images():
    scenes = []
    for weather in ("clear", "overcast", "snow", "fog"):
        cam = Camera(randomization=Randomization(weather={weather: 1.0}, shadow_prob=1.0))
        img = cam.render([Scene(rd.s_bend(), (30.0, 0.3, 0.02), [(50.0, -1.2)], seed=7)])
        assert img.shape == (1, 80, 200, 3)
        scenes.append(img[0])
    assert len({im.tobytes() for im in scenes}) == 4


def test_clip_near():
    square = np.array([[-1.0, 0.0, -1.0], [1.0, 0.0, -1.0], [1.0, 0.0, 3.0], [-1.0, 0.0, 3.0]])
    out = clip_near(square, 1.0)
    assert out[:, 2].min() == pytest.approx(1.0)
    x, z = out[:, 0], out[:, 2]
    area = 0.5 * abs(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1)))
    assert area == pytest.approx(4.0)  # 2 m wide, from z = 1 to 3
    assert clip_near(square, 5.0).shape == (0, 3)
    np.testing.assert_array_equal(clip_near(square, -2.0), square)


@pytest.mark.parametrize(
    "call, exc, match",
    [
        (lambda: CameraConfig(image_size=(2, 100)), ValueError, "image_size"),
        (lambda: CameraConfig(hfov=180.0), ValueError, "hfov"),
        (lambda: CameraConfig(supersample=1.5), ValueError, "supersample"),
        (lambda: Scene(ROAD, (1.0, 2.0)), ValueError, "ego must be three"),
        (lambda: Scene(ROAD, (1.0, 2.0, np.nan)), ValueError, "ego must be three finite"),
        (lambda: Scene(ROAD, (0.0, 0.0, 0.0), [[1.0]]), ValueError, r"obstacles must have shape \(n, 2\)"),
        (lambda: Scene(ROAD, (0.0, 0.0, 0.0), seed=-1), ValueError, "seed must be a non-negative"),
        (lambda: Scene("road", (0.0, 0.0, 0.0)), TypeError, "road must be a Road"),
        (lambda: Camera(config="x"), TypeError, "config must be a CameraConfig"),
        (lambda: NOMINAL.render([ROAD]), TypeError, r"scenes\[0\] must be a Scene"),
        (lambda: Randomization(gamma=(1.5, 0.5)), ValueError, "gamma must be a"),
        (lambda: Randomization(weather={"rain": 1.0}), ValueError, "weather must map"),
        (lambda: CameraConfig().project(np.array([[0.0, 0.0, -1.0]])), ValueError, "in front of the camera"),
    ],
)
def test_bad_arguments(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_montage_cli(tmp_path):
    from examples.vehicle.camera.montage import main

    out = tmp_path / "m.png"
    assert main(["--montage", str(out), "--rows", "2", "--cols", "2", "--scale", "1"]) == 0
    import cv2

    img = cv2.imread(str(out))
    assert img.shape == (2 * (80 + 2) + 2, 2 * (200 + 2) + 2, 3)


def _reference_scenes():
    return [
        Scene(rd.s_bend(), (20.0, 0.5, 0.05), [(40.0, 1.2)], seed=2),  # clear, tree shadows, blur
        Scene(rd.random_road(1), (10.0, -0.5, -0.05), [(30.0, -1.4), (45.0, 1.0)], seed=4, frame=2),  # fog
        Scene(rd.straight(300.0), (100.0, 0.0, 0.0), [(100.5, 3.2), (90.0, 0.0), (97.0, -1.0)], seed=13, frame=5),
        Scene(rd.arc(400.0, kappa=0.02), (50.0, 1.5, 0.3), seed=6, frame=1),
        Scene(rd.random_road(2, length=200.0), (195.0, 0.2, 0.0), [(215.0, 0.0, 0.4)], seed=0, frame=9),
        Scene(rd.s_bend(), (60.0, -1.0, -0.1), [(75.0, -1.0), (85.0, 1.5)], seed=3),
    ]


# SHA-256 prefixes and means of the images of _reference_scenes(), computed with the renderer of commit a6ad55e
# (before it was vectorised): snow, fog, tree shadows, blur, cars alongside and behind, past the road's end.
REFERENCE = {
    "default": (
        ["40e8d4220acf9bd1", "0ced9c2a384f218f", "265e765728b35c62", "3a71b99f0242e844", "e93b5d778f02f4e7",
         "10fe0ccd2ada6cc7"],
        [120.739, 92.011, 124.303, 136.921, 89.66, 97.965],
    ),
    "nominal": (
        ["844d8b1b1edb1f36", "d4ce4fd7322456b7", "1bf747048e02120b", "201d5825f38ec2f8", "72e0ee328abb40b4",
         "1c5086e42fcbdcf4"],
        [106.294, 105.567, 102.287, 107.329, 106.607, 106.562],
    ),
    "supersample=1": (
        ["04ff26cb09c263de", "b9fdf3d21bb00737", "199b5d995fffdbbd", "15a27bb46f45133f", "6c5efa04c2ead8d9",
         "70bd5a5a32b4c2f7"],
        [120.149, 92.174, 124.555, 136.769, 90.33, 97.947],
    ),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_reproduces_the_reference_images(name):
    import hashlib

    camera = {"default": Camera(), "nominal": NOMINAL, "supersample=1": Camera(CameraConfig(supersample=1))}[name]
    scenes = _reference_scenes()
    images = camera.render(scenes * 3)  # more frames than one geometry chunk, mixed roads
    first = images[: len(scenes)]
    for k in (1, 2):
        np.testing.assert_array_equal(images[k * len(scenes) : (k + 1) * len(scenes)], first)
    hashes, means = REFERENCE[name]
    np.testing.assert_allclose([im.mean() for im in first], means, atol=0.01)  # the same look ...
    assert [hashlib.sha256(im.tobytes()).hexdigest()[:16] for im in first] == hashes  # ... to the bit


def test_render_scene_is_the_nominal_image_before_quantisation():
    from examples.vehicle.camera.painter import render_scene

    scene = _reference_scenes()[2]
    ap = sample_appearance(scene.seed, scene.road, Randomization.none())
    img = render_scene(scene, NOMINAL.config, ap)
    assert img.dtype == np.float32 and img.shape == (80, 200, 3)
    np.testing.assert_array_equal(np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8), NOMINAL.render([scene])[0])
