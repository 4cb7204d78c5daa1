"""Tests of the likelihood maps: backgrounds (eq 11), shadows (eq 12), capture volume,
silhouette refinement, edge maps (§4), FrameMaps and its wire form.

Synthetic views are drawn here from a real :class:`Camera`: a textured room,
a coloured "person" (the image of a 3D box and a head), a soft darker
shadow on the floor beside it, sensor noise. The real capture's checks run
on its frames reduced 4x (fast), with the regions of the second person found
by looking at the footage.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from hmcpso_dist.bench.fitness import time_build
from hmcpso_dist.capture.camera import Camera
from hmcpso_dist.imaging.background import LOG_UNIFORM, BackgroundModel, background_from_plates, estimate_noise_sigma
from hmcpso_dist.imaging.edges import edge_map, gradient_edges
from hmcpso_dist.imaging.learned import learn_backgrounds, sample_indices
from hmcpso_dist.imaging.maps import FrameMaps, MapBuilder, MapParams
from hmcpso_dist.imaging.shadows import ShadowParams, shadow_mask
from hmcpso_dist.imaging.silhouette import RefineParams, fill_small_holes, refine_silhouette
from hmcpso_dist.imaging.volume import CaptureVolume, volume_mask
from hmcpso_dist.likelihood.inputs import FitnessMaps, subsample_points

W, H = 320, 240


# --------------------------------------------------------------------------- a synthetic view


def make_camera(name="cam_01", size=(W, H), f=200.0, centre=(-4.0, 0.0, 1.5), tilt=0.12) -> Camera:
    """A camera at ``centre`` looking along world +X, tilted down by ``tilt`` rad."""
    # camera axes in world: x = right (-Y), y = down (-Z), z = forward (+X), then the tilt.
    base = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    c, s = math.cos(tilt), math.sin(tilt)
    tilt_x = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # pitch the view down
    R = tilt_x @ base
    K = np.array([[f, 0, size[0] / 2], [0, f, size[1] / 2], [0, 0, 1]])
    return Camera(name, size, K, np.zeros(4), R, -R @ np.asarray(centre, float))


def person_mask(camera: Camera, position=(0.0, 0.0)) -> np.ndarray:
    """(H, W) bool: the image of a 0.4 x 0.3 x 1.5 m body with a 0.12 m head at ``position``."""
    x, y = position
    mask = np.zeros((camera.size[1], camera.size[0]), np.uint8)
    corners = np.array([[x + dx, y + dy, z] for dx in (-0.15, 0.15) for dy in (-0.2, 0.2) for z in (0.0, 1.5)])
    uv, _ = camera.project(corners)
    cv2.fillConvexPoly(mask, cv2.convexHull(np.rint(uv).astype(np.int32)), 1)
    head, _ = camera.project(np.array([x, y, 1.62]))
    radius = int(round(0.12 * camera.K[0, 0] / (x - camera.center[0])))
    cv2.circle(mask, tuple(int(v) for v in np.rint(head)), radius, 1, -1)
    return mask > 0


def shadow_field(camera: Camera, position=(0.0, 0.0)) -> np.ndarray:
    """(H, W) float32 in [0, 1]: a soft shadow on the floor beside the feet (towards +Y)."""
    x, y = position
    quad = np.array([[x - 0.25, y + 0.2, 0.0], [x + 0.25, y + 0.2, 0.0], [x + 0.35, y + 1.1, 0.0],
                     [x - 0.35, y + 1.1, 0.0]])
    uv, _ = camera.project(quad)
    mask = np.zeros((camera.size[1], camera.size[0]), np.float32)
    cv2.fillConvexPoly(mask, np.rint(uv).astype(np.int32), 1.0)
    return cv2.GaussianBlur(mask, (0, 0), 2.0)


def room(seed=0) -> np.ndarray:
    """(H, W, 3) float32 textured background: smooth colour blotches, stripes and squares."""
    rng = np.random.default_rng(seed)
    base = cv2.resize(rng.uniform(60, 200, (6, 8, 3)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    fine = cv2.GaussianBlur(rng.normal(0, 12, (H, W, 3)).astype(np.float32), (0, 0), 1.5)
    img = base + fine
    img[:, ::23] *= 0.7  # vertical stripes: sharp background edges
    for _ in range(6):
        x0, y0 = rng.integers(0, W - 30), rng.integers(0, H - 30)
        img[y0:y0 + 25, x0:x0 + 25] = rng.uniform(30, 220, 3)
    return img


def render(bg: np.ndarray, persons=(), shadows=(), noise=2.0, seed=0, shade=1.0) -> np.ndarray:
    """A frame: background darkened by the shadows, persons painted on top, noise."""
    rng = np.random.default_rng(seed)
    img = bg.copy()
    for s in shadows:
        img *= (1.0 - 0.45 * s)[..., None]
    yy, xx = np.mgrid[0:H, 0:W]
    for mask in persons:
        # A red shirt with a gentle shading ramp (gradients well below the edge threshold).
        colour = np.stack([40 + 0.05 * yy, 50 + 0.05 * xx, 190 - 0.05 * yy], axis=-1) * shade
        img[mask] = colour[mask]
    img = img + rng.normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a) > 0, np.asarray(b) > 0
    return float((a & b).sum() / max(1, (a | b).sum()))


@pytest.fixture(scope="module")
def scene():
    cam = make_camera()
    bg = room()
    person = person_mask(cam)
    shadow = shadow_field(cam)
    frame = render(bg, [person], [shadow], seed=1)
    plate = render(bg, seed=2)
    return cam, bg, person, shadow, frame, plate


VOLUME = CaptureVolume.around((0.0, 0.0))


# --------------------------------------------------------------------------- eq 11


def test_eq11_log_space_matches_direct_density():
    rng = np.random.default_rng(3)
    m, h, w = 3, 4, 5
    mu = rng.uniform(0, 255, (m, h, w, 3))
    var = rng.uniform(16, 900, (m, h, w, 3))
    model = BackgroundModel.from_moments(mu, var, delta=1e3)
    image = np.clip(np.rint(mu[0] + rng.normal(0, 40, (h, w, 3))), 0, 255).astype(np.uint8)
    fg, best = model.foreground(image)
    # Direct eq 11 in float64 with the model's (rounded) means.
    mu_r = model.means.astype(np.float64)
    dens = np.prod(np.exp(-(image[None] - mu_r) ** 2 / (2 * var)) / np.sqrt(2 * np.pi * var), axis=-1)
    p_bg = dens.mean(axis=0)
    np.testing.assert_array_equal(fg, p_bg < 1.0 / (256**3 * 1e3))
    np.testing.assert_array_equal(best, dens.argmax(axis=0))
    assert 0 < fg.sum() < fg.size  # the test sees both outcomes


def test_eq11_single_component_threshold_and_delta():
    mu = np.full((1, 1, 3), 100.0)
    model = BackgroundModel.from_moments(mu, np.full((1, 1, 3), 25.0))
    # One channel off by d: fg iff d^2 / (2 * 25) > LOG_UNIFORM - 3 * log(sqrt(2 pi) 5).
    d_star = math.sqrt(2 * 25 * (LOG_UNIFORM - 3 * math.log(math.sqrt(2 * math.pi) * 5)))
    for d, expected in ((math.floor(d_star), False), (math.ceil(d_star), True)):
        image = np.array([[[100 + d, 100, 100]]], np.uint8)
        assert model.foreground(image)[0][0, 0] == expected
    # A larger risk factor makes the same pixel background (eq 11: threshold 1 / (256^3 delta)).
    image = np.array([[[100 + math.ceil(d_star), 100, 100]]], np.uint8)
    assert not model.with_delta(1e6).foreground(image)[0][0, 0]


def test_plate_variance_floor_and_noise_estimate(scene):
    *_, plate = scene
    sigma = estimate_noise_sigma(plate)
    assert 1.0 < sigma < 4.0  # noise 2.0, texture biases it up a little
    model = background_from_plates([plate])
    sig = np.sqrt(0.5 / model.weights)
    assert sig.min() >= 4.0 - 1e-3  # floor: (4 grey levels)^2
    assert sig.max() > 8.0  # the misregistration term on the stripes


# --------------------------------------------------------------------------- eq 12


def test_shadow_rule_hsv():
    bg = np.zeros((1, 6, 3), np.uint8)
    img = np.zeros((1, 6, 3), np.uint8)

    def hsv_pixel(h, s, v):
        return cv2.cvtColor(np.array([[[h, s, v]]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0]

    cases = [  # (background HSV, image HSV, shadow?)
        ((60, 100, 200), (60, 100, 120), True),  # darker, same colour
        ((60, 100, 200), (60, 100, 40), False),  # V ratio 0.2 < 0.3: too dark, an object
        ((60, 100, 200), (60, 100, 230), False),  # brighter
        ((60, 100, 200), (120, 100, 120), False),  # hue differs by 60 > 48
        ((178, 120, 200), (3, 120, 120), True),  # hue wraps at 180: difference 5
        ((60, 60, 200), (60, 160, 120), False),  # saturation up by 100 > 40
    ]
    for i, (b, m, _) in enumerate(cases):
        bg[0, i] = hsv_pixel(*b)
        img[0, i] = hsv_pixel(*m)
    got = shadow_mask(img, bg, np.ones((1, 6), bool), ShadowParams(window=1, highlight=1.0))  # eq 12 as printed
    assert got[0].tolist() == [c[2] for c in cases]
    # The extension: up to 30 % brighter with the same colour is a lighting change too.
    lit = shadow_mask(img, bg, np.ones((1, 6), bool), ShadowParams(window=1, highlight=1.3))
    assert lit[0].tolist() == [True, False, True, False, True, False]
    assert not shadow_mask(img, bg, np.zeros((1, 6), bool)).any()
    assert not shadow_mask(img, bg, np.ones((1, 6), bool), ShadowParams(enabled=False)).any()


# --------------------------------------------------------------------------- silhouettes


def test_silhouette_with_plates(scene):
    cam, bg, person, shadow, frame, plate = scene
    builder = MapBuilder.from_plates([cam], [plate], volume=VOLUME)
    maps = builder.build(7, [frame])
    sil = maps.silhouettes[0]
    assert iou(sil, person) >= 0.95
    shadow_px = (shadow > 0.5) & ~person
    assert shadow_px.sum() > 200
    assert (sil[shadow_px] == 0).mean() >= 0.90
    # Without the shadow test the shadow is foreground: the test above can fail.
    no_shadows = MapBuilder.from_plates([cam], [plate], volume=VOLUME,
                                        params=MapParams(shadows=ShadowParams(enabled=False)))
    assert (no_shadows.build(7, [frame]).silhouettes[0][shadow_px] == 0).mean() < 0.5


def walk_frames(cam, bg, n=24, still=0, span=1.0):
    """``n`` frames of the person crossing the room along Y from -span to +span m (the first
    ``still`` frames at y = 0, swaying: shading and position drift as a standing person's do)."""
    frames, masks = [], []
    for k in range(n):
        if k < still:
            pos, shade = (0.0, 0.01 * math.sin(k)), 1.0 + 0.06 * math.sin(0.7 * k)
        else:
            pos, shade = (0.0, span * (-1.0 + 2.0 * (k - still) / max(1, n - still - 1))), 1.0
        mask = person_mask(cam, pos)
        frames.append([render(bg, [mask], [shadow_field(cam, pos)], seed=100 + k, shade=shade)])
        masks.append(mask)
    return frames, masks


def test_silhouette_learned_from_a_moving_person(scene):
    cam, bg, *_ = scene
    frames, masks = walk_frames(cam, bg)
    builder = MapBuilder.from_frames([cam], frames, volume=VOLUME)
    assert builder.backgrounds[0].source == "learned"
    scores = [iou(builder.build(k, frames[k]).silhouettes[0], masks[k]) for k in (3, 12, 20)]
    assert min(scores) >= 0.90, scores


def test_learned_background_survives_a_subject_standing_still_most_of_the_time(scene):
    # 14 of 24 frames at one spot: a temporal median keeps the person in the
    # background there; the per-pixel mode does not (ALGORITHM.md §3.1, imaging.background).
    cam, bg, *_ = scene
    frames, masks = walk_frames(cam, bg, n=24, still=14, span=2.4)
    mode = MapBuilder(cameras=[cam], backgrounds=learn_backgrounds(frames), volume=VOLUME)
    median = MapBuilder(cameras=[cam], backgrounds=learn_backgrounds(frames, n_groups=1), volume=VOLUME)
    k = 5  # standing still
    got_mode = iou(mode.build(k, frames[k]).silhouettes[0], masks[k])
    got_median = iou(median.build(k, frames[k]).silhouettes[0], masks[k])
    assert got_mode >= 0.90 > got_median, (got_mode, got_median)


def test_person_outside_the_capture_volume_is_removed(scene):
    cam, bg, person, shadow, _, plate = scene
    other = person_mask(cam, (0.0, 3.0))  # 3 m to the side: outside the 2.5 m box
    assert other.sum() > 500 and not (other & person).any()
    frame = render(bg, [person, other], [shadow], seed=5)
    builder = MapBuilder.from_plates([cam], [plate], volume=VOLUME)
    sil = builder.build(0, [frame]).silhouettes[0]
    assert (sil[other] > 0).mean() < 0.02
    assert iou(sil, person) >= 0.95
    # Without the volume (and keeping every component) the other person is foreground.
    loose = MapBuilder.from_plates([cam], [plate], volume=VOLUME, params=MapParams(
        use_volume=False, refine=RefineParams(keep_all=True)))
    assert (loose.build(0, [frame]).silhouettes[0][other] > 0).mean() > 0.9


def test_refine_drops_speckle_and_fills_small_holes():
    raw = np.zeros((200, 200), bool)
    raw[50:150, 60:120] = True
    raw[90:100, 85:95] = False  # a small hole
    raw[10, 10] = raw[180, 20] = True  # speckle
    raw[20:24, 170:174] = True  # a small blob far away
    out = refine_silhouette(raw, RefineParams())
    assert out.dtype == np.uint8 and set(np.unique(out)) <= {0, 255}
    assert out[95, 90] == 255 and out[10, 10] == 0 and out[22, 172] == 0
    assert out[50:150, 60:120].all()
    # A hole larger than the cap stays open.
    ring = np.zeros((200, 200), np.uint8)
    ring[20:180, 20:180] = 1
    ring[40:160, 40:160] = 0
    assert fill_small_holes(ring, 100)[100, 100] == 0
    assert fill_small_holes(ring, 120 * 120)[100, 100] == 255
    # Any mask type, the same silhouette (a bool mask is read as its bytes, a uint8 one thresholded).
    for mask in (raw.astype(np.uint8), raw.astype(np.uint8) * 255, raw.astype(np.float32)):
        np.testing.assert_array_equal(refine_silhouette(mask, RefineParams()), out)
    np.testing.assert_array_equal(fill_small_holes(ring.astype(bool), 120 * 120), fill_small_holes(ring * 7, 120 * 120))
    assert set(np.unique(fill_small_holes(ring * 7, 0))) == {0, 255}


def test_small_holes_are_the_enclosed_components_with_or_without_a_background_frame():
    """With a background frame all round, the holes are found by clearing the outside and labelling
    what is left; without one, by labelling everything: both are the background's 4-connected
    components that touch no border, up to the area cap."""
    rng = np.random.default_rng(21)

    def enclosed(mask, max_area):  # the definition, labelled over the whole mask
        out = np.where(mask > 0, np.uint8(255), np.uint8(0))
        n, labels, stats, _ = cv2.connectedComponentsWithStats((out == 0).astype(np.uint8), connectivity=4)
        h, w = out.shape
        for label in range(1, n):
            x, y, bw, bh, area = stats[label]
            if x > 0 and y > 0 and x + bw < w and y + bh < h and area <= max_area:
                out[labels == label] = 255
        return out

    for trial in range(40):
        h, w = int(rng.integers(20, 90)), int(rng.integers(20, 90))
        mask = (cv2.GaussianBlur(rng.random((h, w)), (0, 0), float(rng.uniform(1, 4))) > 0.5).astype(np.uint8)
        if trial % 2:
            mask = cv2.copyMakeBorder(mask[1:-1, 1:-1], 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)  # framed
        for max_area in (0, 5, 40, float(mask.size)):
            np.testing.assert_array_equal(fill_small_holes(mask * 255, max_area), enclosed(mask, max_area),
                                          err_msg=f"trial {trial}, cap {max_area}")
    # a framed mask whose holes are all filled, and one with none
    ring = np.zeros((30, 30), np.uint8)
    ring[5:25, 5:25] = 255
    ring[10:20, 10:20] = 0
    assert fill_small_holes(ring, 100)[10:20, 10:20].all()
    ring[10:20, 10:20] = 255
    np.testing.assert_array_equal(fill_small_holes(ring, 100), ring)


# --------------------------------------------------------------------------- capture volume


def test_volume_mask_is_the_projected_box():
    cam = make_camera()
    box = CaptureVolume.around((0.0, 0.0), (0.5, 0.5, 0.8))
    mask = volume_mask(cam, box, step=4, margin_px=0)
    uv, depth = cam.project(box.corners())
    assert np.all(depth > 0)
    hull = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(np.rint(uv).astype(np.int32)), 1)
    assert iou(mask, hull) > 0.95
    # Behind the camera: nothing; around the camera: everything.
    behind = CaptureVolume.around(cam.center - 3 * cam.R[2], (0.5, 0.5, 0.5), floor=None)
    assert not volume_mask(cam, behind).any()
    around = CaptureVolume.around(cam.center, (0.5, 0.5, 0.5), floor=None)
    assert volume_mask(cam, around).all()
    with pytest.raises(ValueError):
        CaptureVolume((0, 0, 0), (1, -1, 1))


def test_default_volume_from_cameras():
    cams = [make_camera("a", centre=(-4.0, 0.0, 1.5)),
            Camera("b", (W, H), make_camera().K, np.zeros(4), *_looking_at((0.0, -4.0, 1.5), (0.0, 0.0, 1.0)))]
    vol = CaptureVolume.from_cameras(cams)
    assert abs(vol.centre[0]) < 0.3 and abs(vol.centre[1]) < 0.3
    assert vol.centre[2] == pytest.approx(vol.half_extents[2])  # standing on z = 0


def _looking_at(centre, target):
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ np.asarray(centre, float)


# --------------------------------------------------------------------------- edges


def test_edge_map_on_the_person_boundary(scene):
    cam, bg, person, shadow, frame, plate = scene
    sil = person.astype(np.uint8) * 255
    edge = edge_map(frame, sil)
    assert edge.dtype == np.uint8 and edge.max() == 255 and edge.min() == 0
    value = edge / 255.0
    assert 0.0 <= value.min() and value.max() == 1.0
    boundary = cv2.morphologyEx(sil, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    near = cv2.dilate(boundary.astype(np.uint8), np.ones((13, 13), np.uint8)) > 0
    assert value[near].sum() >= 0.8 * value.sum()
    assert value[~cv2.dilate(sil, np.ones((25, 25), np.uint8)).astype(bool)].max() == 0  # masked by the silhouette
    assert not edge_map(frame, np.zeros_like(sil)).any()


def test_gradient_threshold_matches_weighted_sobel():
    rng = np.random.default_rng(4)
    grey = cv2.GaussianBlur(rng.integers(0, 256, (40, 50)).astype(np.uint8), (5, 5), 1.0)
    kx = np.array([[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]]) / 8.0
    gx = cv2.filter2D(grey.astype(np.float64), -1, kx, borderType=cv2.BORDER_REFLECT_101)
    gy = cv2.filter2D(grey.astype(np.float64), -1, kx.T, borderType=cv2.BORDER_REFLECT_101)
    np.testing.assert_array_equal(gradient_edges(grey), gx**2 + gy**2 >= 16)


def test_gradient_edges_are_opencvs_integer_sobel_at_every_size_and_border():
    """The compiled pass gives what OpenCV's two 16-bit Sobels, squared in int32, give: on random
    images of every shape down to one pixel (its border reflects as OpenCV's does), on a view of a
    larger image, at the full range of grey levels and at several thresholds."""
    rng = np.random.default_rng(11)

    def opencv(grey, threshold2):
        gx = cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3).astype(np.int32)
        gy = cv2.Sobel(grey, cv2.CV_16S, 0, 1, ksize=3).astype(np.int32)
        return gx * gx + gy * gy >= 64.0 * threshold2

    shapes = [(1, 1), (1, 2), (2, 1), (1, 9), (9, 1), (2, 2), (3, 3), (2, 7), (37, 53), (120, 80)]
    for h, w in shapes:
        for grey in (rng.integers(0, 256, (h, w), dtype=np.uint8), np.full((h, w), 255, np.uint8),
                     (rng.integers(0, 2, (h, w)) * 255).astype(np.uint8)):
            for threshold2 in (16.0, 0.0, 2.5, 4000.0):
                np.testing.assert_array_equal(gradient_edges(grey, threshold2), opencv(grey, threshold2),
                                              err_msg=f"{h}x{w} at {threshold2}")
    big = rng.integers(0, 256, (60, 90), dtype=np.uint8)
    view = big[7:50:2, 5:80]  # not contiguous: the rows step over the image
    np.testing.assert_array_equal(gradient_edges(view), opencv(np.ascontiguousarray(view), 16.0))
    assert gradient_edges(np.zeros((0, 5), np.uint8)).shape == (0, 5)


def test_edge_map_with_the_silhouettes_box_given_or_found_and_from_any_mask(scene):
    """The box the builder passes is the one edge_map would find; a bool, 0/1 or 0/255 silhouette
    gives the same map (a uint8 one is dilated as it is)."""
    _, _, person, _, frame, _ = scene
    sil = person.astype(np.uint8) * 255
    expected = edge_map(frame, sil)
    assert expected.any()
    np.testing.assert_array_equal(edge_map(frame, sil, box=cv2.boundingRect(sil)), expected)
    np.testing.assert_array_equal(edge_map(frame, person), expected)
    np.testing.assert_array_equal(edge_map(frame, person.astype(np.uint8)), expected)
    np.testing.assert_array_equal(edge_map(frame, person.astype(np.float32) * 0.7), expected)
    assert not edge_map(frame, sil, box=(0, 0, 0, 0)).any()


# --------------------------------------------------------------------------- FrameMaps


def test_frame_maps_round_trip_and_protocol(scene):
    from hmcpso_dist import wire

    cam, bg, person, shadow, frame, plate = scene
    cam2 = make_camera("cam_02", centre=(-4.0, 0.3, 1.5))
    builder = MapBuilder.from_plates([cam, cam2], [plate, plate], volume=VOLUME)
    maps = builder.build(11, [frame, frame])
    assert maps.build_ms > 0 and maps.fg_points.shape == (2, 256, 2) and maps.fg_points.dtype == np.int32
    assert maps.nbytes == sum(a.nbytes for a in maps.to_buffers()[1].values())
    description, arrays = maps.to_buffers()
    for form in (arrays, list(arrays.values())):
        back = FrameMaps.from_buffers(description, form)
        assert back.frame == 11 and back.camera_names == ("cam_01", "cam_02") and back.build_ms == maps.build_ms
        for a, b in zip(maps.silhouettes + maps.edges, back.silhouettes + back.edges):
            assert a.dtype == b.dtype and np.array_equal(a, b)
        for name in ("fg_points", "fg_counts", "fg_pixels"):
            assert np.array_equal(getattr(maps, name), getattr(back, name))
    assert np.shares_memory(FrameMaps.from_buffers(description, arrays).silhouettes[0], maps.silhouettes[0])
    # Through the wire codec, as the master sends it.
    frames = wire.encode(wire.Message("frame", run="r", frame=11, arrays=dict(arrays),
                                              meta={"maps": description}))
    message = wire.decode([bytes(f) for f in frames])
    back = FrameMaps.from_buffers(message.meta["maps"], message.arrays)
    assert np.array_equal(back.edges[1], maps.edges[1]) and np.array_equal(back.fg_points, maps.fg_points)
    bad = dict(arrays, fg_counts=arrays["fg_counts"].astype(np.int64))
    with pytest.raises(ValueError, match="fg_counts"):
        FrameMaps.from_buffers(description, bad)
    with pytest.raises(ValueError):
        FrameMaps.from_buffers({**description, "version": 99}, arrays)


def test_foreground_subsample_is_the_fitness_pick(scene):
    from hmcpso_dist.likelihood.inputs import subsample_foreground

    cam, _, _, _, frame, plate = scene
    sil = person_mask(cam).astype(np.uint8) * 255
    pts, n = subsample_points(sil, 256)
    assert n == int((sil > 0).sum()) and pts.shape == (256, 2)
    np.testing.assert_array_equal(pts, subsample_foreground(sil, 256))
    # the rule itself: pixel floor((i + 0.5) N / count) of the N foreground pixels in raster order
    raster = np.argwhere(sil)[:, ::-1]
    np.testing.assert_array_equal(pts, raster[((np.arange(256) + 0.5) * n / 256).astype(int)])
    few = np.zeros_like(sil)
    few[5, 7] = few[9, 2] = 255
    np.testing.assert_array_equal(subsample_points(few)[0], [[7, 5], [2, 9]])
    # the builder's pick, sent with the maps, is the one the fitness draws from the same silhouettes
    maps = MapBuilder.from_plates([cam], [plate], volume=VOLUME).build(0, [frame])
    assert maps.fg_counts[0] > 0
    np.testing.assert_array_equal(FitnessMaps.from_frame_maps(maps).fg_points,
                                  FitnessMaps.from_arrays(maps.silhouettes, maps.edges).fg_points)


def test_time_build_is_the_wall_time_of_whole_builds_in_ms(scene):
    cam, _, _, _, frame, plate = scene
    builder = MapBuilder.from_plates([cam], [plate], volume=VOLUME)
    # one timed build encloses the builder's own timing of that build (its "total", ms)
    assert time_build(builder, [frame], repeat=1) >= builder.last_timings["total"] > 0


def test_build_timings_and_wrong_inputs(scene):
    cam, _, _, _, frame, plate = scene
    builder = MapBuilder.from_plates([cam], [plate], volume=VOLUME)
    builder.build(0, [frame])
    assert set(builder.last_timings) >= {"background", "shadows", "refine", "edges", "total"}
    with pytest.raises(ValueError):
        builder.build(0, [frame, frame])
    with pytest.raises(ValueError):
        builder.build(0, [frame[:100]])
    with pytest.raises(ValueError):
        MapBuilder([cam], [background_from_plates([plate[:100, :100]])])


def test_sample_indices():
    assert sample_indices(10, 50).tolist() == list(range(10))
    idx = sample_indices(100, 50)
    assert len(idx) == 50 and idx[0] == 0 and idx[-1] == 99 and np.all(np.diff(idx) > 0)


# --------------------------------------------------------------------------- the real capture

SCALE = 4  # the real 1088 x 1920 views reduced 4x for speed
# Where the second person stands (full-size pixels, x0, y0, x1, y1), and frames in
# which the subject does not reach into that region (from looking at the footage).
SECOND_PERSON = {0: ((0, 250, 130, 780), (30, 60, 90)), 1: ((760, 440, 860, 900), (24, 30))}


def _scaled(camera: Camera, s: int) -> Camera:
    K = camera.K.copy()
    K[:2] /= s
    K[0, 2] = (camera.K[0, 2] + 0.5) / s - 0.5  # pixel centres stay on the same rays
    K[1, 2] = (camera.K[1, 2] + 0.5) / s - 0.5
    return Camera(camera.name, (camera.size[0] // s, camera.size[1] // s), K, camera.dist, camera.R, camera.t)


@pytest.fixture(scope="module")
def real(balancing_capture):
    from hmcpso_dist.capture.reader import Capture

    def small(images):
        return [cv2.resize(im, (im.shape[1] // SCALE, im.shape[0] // SCALE), interpolation=cv2.INTER_AREA)
                for im in images]

    with Capture.open(balancing_capture) as capture:
        cams = [_scaled(c, SCALE) for c in capture.cameras]
        full_cams = capture.cameras
        wanted = sorted({int(k) for k in sample_indices(capture.n_frames, 34)} | {24, 30, 60, 90})
        frames = {k: small(capture.frame(k)) for k in wanted}
    learn = [frames[int(k)] for k in sample_indices(100, 34)]
    builder = MapBuilder.from_frames(cams, learn)
    return builder, frames, full_cams


@pytest.mark.slow
def test_real_capture_silhouettes(real):
    from hmcpso_dist.trackers.initialisation import nearest_point_to_rays, pixel_rays

    builder, frames, full_cams = real
    default = CaptureVolume.from_cameras(full_cams)
    tight = CaptureVolume(default.centre, (1.0, 1.0, 1.1))  # the subject's reach, inside the default box
    for k in (30, 60, 90):
        maps = builder.build(k, frames[k])
        origins, directions = [], []
        for c, cam in enumerate(builder.cameras):
            sil = maps.silhouettes[c] > 0
            assert sil.mean() > 0.01, f"camera {c} frame {k}: empty silhouette"
            assert sil[volume_mask(cam, tight)].sum() >= 0.95 * sil.sum()
            v, u = np.nonzero(sil)
            o, d = pixel_rays(cam, np.array([[u.mean(), v.mean()]]))
            origins.append(o)
            directions.append(d[0])
        # The views agree on where the subject is: the silhouette centroids' rays
        # meet near the middle of the default capture volume, at body height.
        point = nearest_point_to_rays(np.array(origins), np.array(directions))
        assert np.hypot(point[0] - default.centre[0], point[1] - default.centre[1]) < 0.5
        assert 0.4 < point[2] < 1.4


@pytest.mark.slow
def test_real_capture_second_person_is_not_foreground(real):
    builder, frames, _ = real
    for c, ((x0, y0, x1, y1), ks) in SECOND_PERSON.items():
        for k in ks:
            sil = builder.build(k, frames[k]).silhouettes[c]
            region = sil[y0 // SCALE:y1 // SCALE, x0 // SCALE:x1 // SCALE]
            assert (region > 0).mean() < 0.05, f"camera {c} frame {k}"


# --------------------------------------------------------------------------- the debug view


def test_maps_command_writes_the_pictures(tmp_path, scene):
    from click.testing import CliRunner

    from hmcpso_dist.body.model import BodyModel
    from hmcpso_dist.capture.writer import write_capture
    from hmcpso_dist.commands.maps import command

    cam, bg, person, shadow, frame, plate = scene
    cams = [cam, make_camera("cam_02", centre=(-4.0, 0.4, 1.5))]
    frames = [[render(bg, [person_mask(c)], [shadow_field(c)], seed=20 + k) for k in range(2)] for c in cams]
    path = write_capture(tmp_path / "cap", cams, frames, 30.0, background=[plate, plate], subject_height=1.75)
    pose = BodyModel(height=1.75).neutral_pose(root=(0.0, 0.0, None))
    out = tmp_path / "out"
    result = CliRunner().invoke(command, [str(path), "--frame", "1", "--out", str(out),
                                          "--pose", ",".join(f"{v:.6f}" for v in pose)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    for name in ("cam_01", "cam_02"):
        for kind in ("image", "silhouette", "edges", "stages", "overlay"):
            picture = cv2.imread(str(out / f"{name}_{kind}.png"), cv2.IMREAD_UNCHANGED)
            assert picture is not None and picture.shape[:2] == (H, W), (name, kind)
    sil = cv2.imread(str(out / "cam_01_silhouette.png"), cv2.IMREAD_UNCHANGED)
    assert iou(sil, person) > 0.9
    overlay = cv2.imread(str(out / "cam_01_overlay.png"))
    cyan = (overlay[..., 0] > 200) & (overlay[..., 1] > 200) & (overlay[..., 2] < 90)
    assert cyan.sum() > 50  # the projected body parts
    bad = CliRunner().invoke(command, [str(path), "--frame", "1", "--out", str(out), "--pose", "1,2,3"])
    assert bad.exit_code != 0 and "34 DOF" in str(bad.exception)


def test_a_camera_facing_away_is_blind_and_an_empty_view_is_all_background(scene):
    from hmcpso_dist.imaging.volume import blind_cameras

    front = make_camera("front", centre=(-4.0, 0.0, 1.5))
    away = Camera("away", (W, H), front.K, np.zeros(4), *_looking_at((-4.0, 0.0, 1.5), (-8.0, 0.0, 1.5)))
    volume = CaptureVolume((0.0, 0.0, 1.1))
    assert blind_cameras([front, away], volume) == [1]
    assert not volume_mask(away, volume).any()
    # A view the box has left (it follows the subject) gives no foreground, not a crash.
    model = background_from_plates([render(room())])
    image = render(room(), persons=[person_mask(front)])
    fg, best = model.foreground(image, (slice(0, 0), slice(0, 0)))
    assert fg.shape == model.shape and not fg.any() and not best.any()
