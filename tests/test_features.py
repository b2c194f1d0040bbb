"""Optical-flow prediction and Harris refinement against synthetic truth (tests/blob_images.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from blob_images import Scene, random_scene, render, signed_edge_distance

from batbench.errors import InputError
from batbench.features import (
    CornerConfig,
    CornerReason,
    FlowConfig,
    FlowReason,
    OpticalFlowTracker,
    build_pyramid,
    predict_flow,
    refine_click,
    refine_markers,
)


def _affine(rotation_deg, scale, shift, centre):
    th = np.deg2rad(rotation_deg)
    lin = scale * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    t = np.asarray(centre) - lin @ np.asarray(centre) + np.asarray(shift)
    return np.column_stack([lin, t])


def _single_dot(shape, uv, *, peak=180.0, sigma=1.2, base=100.0):
    return Scene(shape=shape, markers=np.atleast_2d(np.asarray(uv, float)),
                 peaks=np.full(len(np.atleast_2d(uv)), peak),
                 sigmas=np.full(len(np.atleast_2d(uv)), sigma), shading=(base, 0, 0, 0, 1, 0),
                 polygon_normals=np.zeros((0, 2)), polygon_offsets=np.zeros(0), background=base)


# --------------------------------------------------------------------------------------------
# optical flow
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("motion", ["translation", "warp"])
def test_flow_recovers_known_subpixel_motion(motion):
    rng = np.random.default_rng(11)
    errors = []
    for trial in range(6):
        scene = random_scene((240, 240), 12, rng=rng, edge_fraction=0.3, min_distance=20)
        image0, truth0 = render(scene, rng=trial)
        shift = rng.uniform(-4.0, 4.0, 2)
        if motion == "translation":
            affine = _affine(0.0, 1.0, shift, (120, 120))
        else:
            affine = _affine(rng.uniform(-2, 2), 1 + rng.uniform(-0.02, 0.02), shift, (120, 120))
        image1, truth1 = render(scene, rng=trial + 100, affine=affine)
        pred = predict_flow(image0, image1, truth0)
        assert pred.ok.all(), pred.reason
        errors.append(np.hypot(*(pred.uv - truth1).T))
    errors = np.concatenate(errors)
    assert errors.max() < 0.2, errors.max()
    assert np.median(errors) < 0.06


def test_flow_reuses_pyramids_and_matches_one_opencv_call():
    rng = np.random.default_rng(2)
    # dots down to 3 px from the border, where OpenCV's coarse levels fail and it recovers
    scenes = [random_scene((160, 200), 10, rng=rng, margin=3.0) for _ in range(2)]
    frames = {(c, f): render(s, rng=10 * c + f, affine=_affine(0, 1, (2.7 * f, -1.4 * f),
                                                                 (100, 80)))
              for c, s in enumerate(scenes) for f in range(5)}
    config = FlowConfig(fb_threshold=1e9, min_ncc=None)  # compare LK itself
    tracker = OpticalFlowTracker(config, max_cached=4)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, config.max_iterations,
                config.epsilon)
    n_lost = 0
    for f in range(4):
        for c in range(2):
            (image0, uv0), (image1, _) = frames[c, f], frames[c, f + 1]
            pred = tracker.predict(image0, image1, uv0, camera=c, frame=f)
            # oracle: OpenCV's own multi-level call on the raw images
            ref, status, _ = cv2.calcOpticalFlowPyrLK(
                image0, image1, uv0.astype(np.float32).reshape(-1, 1, 2), None,
                winSize=(config.window, config.window), maxLevel=config.levels,
                criteria=criteria, minEigThreshold=config.min_eigen_threshold)
            _, back_status, _ = cv2.calcOpticalFlowPyrLK(
                image1, image0, ref, None, winSize=(config.window, config.window),
                maxLevel=config.levels, criteria=criteria,
                minEigThreshold=config.min_eigen_threshold)
            lost = ~(status.reshape(-1).astype(bool) & back_status.reshape(-1).astype(bool))
            np.testing.assert_array_equal(pred.reason == FlowReason.LOST, lost)
            np.testing.assert_allclose(pred.uv[pred.ok], ref.reshape(-1, 2)[pred.ok], atol=1e-3)
            n_lost += int(lost.sum())
    assert n_lost > 0  # the comparison covered OpenCV's failures too
    # each frame of each camera built once; frames 1..3 reused as reference frames
    assert tracker.cache.n_builds == 2 * 5
    assert tracker.cache.n_hits == 2 * 3
    assert tracker.cache.n_stale == 0
    assert len(tracker.cache) == 4


def test_flow_tracks_an_isolated_dot_whose_coarse_levels_are_flat():
    """As in OpenCV, a level too flat for LK is skipped, not fatal (only level 0 decides)."""
    scene = _single_dot((256, 256), [[120.3, 124.6]], sigma=1.0, peak=60.0)
    image0, _ = render(scene, rng=0, noise=1.0)
    image1, truth1 = render(scene, rng=1, noise=1.0, affine=_affine(0, 1, (3.3, -2.1), (128, 128)))
    pyramid = build_pyramid(image0)
    assert len(pyramid) == 4
    _, status, _ = cv2.calcOpticalFlowPyrLK(  # the top level alone loses the dot
        pyramid[3], build_pyramid(image1)[3], np.float32([[[15.04, 15.58]]]), None,
        winSize=(21, 21), maxLevel=0)
    assert not status.any()
    pred = predict_flow(image0, image1, scene.markers)
    assert pred.ok.all()
    assert np.hypot(*(pred.uv - truth1).T).max() < 0.1


def test_pyramid_cache_rebuilds_a_reused_key_and_evicts_oldest():
    rng = np.random.default_rng(3)
    scene = random_scene((96, 96), 3, rng=rng)
    a, uv = render(scene, rng=0)
    b, _ = render(scene, rng=1, affine=_affine(0, 1, (1.0, 0.5), (48, 48)))
    tracker = OpticalFlowTracker(max_cached=2)
    first = tracker.predict(a, b, uv, camera="c", frame=0)
    # the same key for a different image: detected, rebuilt, counted, result still right
    swapped = tracker.predict(b, a, first.uv, camera="c", frame=0)
    assert tracker.cache.n_stale == 2
    np.testing.assert_allclose(swapped.uv, predict_flow(b, a, first.uv).uv)
    tracker.predict(a, b, uv, camera="c", frame=5)
    assert ("c", 0) not in tracker.cache and ("c", 5) in tracker.cache


def test_flow_rejects_markers_that_vanish():
    """Dots occluded in the next frame are rejected; visible ones are kept."""
    rng = np.random.default_rng(0)
    n_vanish, n_rejected, n_fb, reasons_visible = 0, 0, 0, []
    fb_only = FlowConfig(min_ncc=None)
    for trial in range(20):
        scene = random_scene((200, 200), 10, rng=rng, edge_fraction=0.3, min_distance=25)
        image0, uv0 = render(scene, rng=trial)
        drop = np.zeros(10, bool)
        drop[:3] = True
        image1, _ = render(scene, rng=trial + 50, affine=_affine(0, 1, (0.6, -0.4), (100, 100)),
                           drop=drop)
        pred = predict_flow(image0, image1, uv0)
        n_vanish += 3
        n_rejected += int((~pred.ok[:3]).sum())
        assert np.isnan(pred.uv[:3][~pred.ok[:3]]).all()
        reasons_visible.append(pred.reason[3:])
        n_fb += int(np.isin(predict_flow(image0, image1, uv0, config=fb_only).reason[:3],
                            [FlowReason.FORWARD_BACKWARD, FlowReason.LOST]).sum())
    assert (np.concatenate(reasons_visible) == FlowReason.OK).all()
    assert n_rejected >= 0.85 * n_vanish, (n_rejected, n_vanish)  # 56 of 60 measured
    # the forward-backward check alone catches most of them
    assert n_fb >= 0.5 * n_vanish, (n_fb, n_vanish)  # 39 of 60 measured


def test_flow_forward_backward_gate_and_covariance():
    rng = np.random.default_rng(4)
    scene = random_scene((128, 128), 5, rng=rng)
    image0, uv0 = render(scene, rng=0)
    image1, _ = render(scene, rng=1, affine=_affine(0, 1, (1.3, 0.2), (64, 64)))
    pred = predict_flow(image0, image1, uv0, config=FlowConfig(sigma_flow=0.7, fb_gain=2.0))
    assert pred.ok.all()
    expected = (0.7**2 + (2.0 * pred.fb_error) ** 2)[:, None, None] * np.eye(2)
    np.testing.assert_allclose(pred.cov, expected)
    strict = predict_flow(image0, image1, uv0, config=FlowConfig(fb_threshold=1e-9))
    assert (strict.reason == FlowReason.FORWARD_BACKWARD).all()
    assert np.isnan(strict.uv).all() and np.isnan(strict.cov).all()
    np.testing.assert_allclose(strict.fb_error, pred.fb_error)


def test_flow_missing_outside_and_flat():
    scene = _single_dot((64, 64), [[30.2, 31.7]])
    image0, _ = render(scene, rng=0, noise=0.0)
    image1, _ = render(scene, rng=1, noise=0.0, affine=_affine(0, 1, (1.0, 0.0), (32, 32)))
    uv = np.array([[30.2, 31.7], [np.nan, 3.0], [-4.0, 10.0], [10.0, 10.0]])
    pred = predict_flow(image0, image1, uv)
    assert pred.reason.tolist() == [FlowReason.OK, FlowReason.NOT_REQUESTED,
                                    FlowReason.OUTSIDE_IMAGE, FlowReason.LOST]
    assert abs(pred.uv[0, 0] - 31.2) < 0.05 and abs(pred.uv[0, 1] - 31.7) < 0.05
    empty = predict_flow(image0, image1, np.zeros((0, 2)))
    assert empty.uv.shape == (0, 2) and empty.cov.shape == (0, 2, 2)


def test_flow_input_errors():
    image = np.zeros((32, 32), np.uint8)
    with pytest.raises(InputError, match="uint8"):
        predict_flow(image.astype(float), image, np.zeros((1, 2)))
    with pytest.raises(InputError, match="differ in size"):
        predict_flow(image, np.zeros((32, 40), np.uint8), np.zeros((1, 2)))
    with pytest.raises(InputError, match=r"\(N, 2\)"):
        predict_flow(image, image, np.zeros(2))
    with pytest.raises(InputError, match="window"):
        FlowConfig(window=20)
    assert len(build_pyramid(image, config=FlowConfig(levels=2))) <= 3


# --------------------------------------------------------------------------------------------
# Harris refinement
# --------------------------------------------------------------------------------------------


def test_harris_response_of_a_dot_peaks_at_its_centre():
    """The experiment behind the design: Harris finds dots, at their centre pixel."""
    rng = np.random.default_rng(5)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (11, 11))
    for _ in range(20):
        centre = 20 + rng.uniform(-0.45, 0.45, 2)
        image, _ = render(_single_dot((41, 41), centre, sigma=rng.uniform(1.0, 1.5)), rng=0,
                          noise=0.0)
        tophat = cv2.morphologyEx(image, cv2.MORPH_TOPHAT, kernel).astype(np.float32) / 255
        response = cv2.cornerHarris(tophat, 5, 3, 0.04)
        v, u = np.unravel_index(np.argmax(response), response.shape)
        assert (u, v) == tuple(np.rint(centre).astype(int))
        assert response[v, u] > 0  # corner-like: both eigenvalues large


@pytest.mark.parametrize(("subpixel", "median_max", "p95_max"),
                         [("gaussian", 0.1, 0.4), ("harris", 0.15, 0.4)])
def test_corner_refinement_accuracy_on_rendered_dots(subpixel, median_max, p95_max):
    rng = np.random.default_rng(7)
    config = CornerConfig(subpixel=subpixel)
    errors, near_edge, found = [], [], []
    for trial in range(80):
        scene = random_scene((160, 160), 8, rng=rng, edge_fraction=0.4)
        image, truth = render(scene, rng=trial, noise=3.0)
        predicted = truth + rng.normal(0.0, 1.0, truth.shape)
        cov = np.tile(np.eye(2), (len(truth), 1, 1))
        meas = refine_markers(image, predicted, cov, config=config)
        errors.append(np.hypot(*(meas.uv - truth).T))
        near_edge.append(np.abs(signed_edge_distance(scene, truth)) < 6)
        found.append(meas.found)
    errors, near_edge, found = map(np.concatenate, (errors, near_edge, found))
    assert found.mean() >= 0.98
    assert near_edge.sum() > 250
    e = errors[found]
    assert np.median(e) <= median_max and np.percentile(e, 95) <= p95_max
    assert np.median(errors[found & near_edge]) <= 0.3  # the target near the membrane edge
    assert np.median(errors[found & ~near_edge]) <= median_max


def test_corner_missing_when_no_dot_in_the_gate():
    scene = _single_dot((80, 80), [[40.3, 39.6]])
    image, _ = render(scene, rng=0)
    cov_u = np.diag([9.0, 0.25])  # long along u, short along v
    pred = np.array([[40.3 + 3.0, 39.6], [40.3, 39.6 + 3.0], [15.0, 60.0]])
    meas = refine_markers(image, pred, np.stack([cov_u, cov_u, np.eye(2)]),
                          config=CornerConfig(separation_gate=0.0, min_separation=0.0))
    # 3 px along u is 1 sigma; along v it is 4.2 sigma (gate 3)
    assert meas.reason.tolist() == [CornerReason.FOUND, CornerReason.NO_FEATURE,
                                    CornerReason.NO_FEATURE]
    assert np.hypot(*(meas.uv[0] - [40.3, 39.6])) < 0.1
    assert 0.9 < meas.distance[0] < 1.1
    np.testing.assert_allclose(meas.cov[0], 0.25 * np.eye(2))
    assert np.isnan(meas.uv[1:]).all() and np.isnan(meas.cov[1:]).all()


def test_corner_ambiguous_when_predictions_too_close():
    dots = np.array([[30.4, 30.2], [34.6, 30.7], [70.3, 60.1]])
    image, _ = render(_single_dot((100, 100), dots), rng=0)
    cov = np.tile(np.eye(2), (3, 1, 1))
    meas = refine_markers(image, dots + 0.3, cov)
    assert meas.reason.tolist() == [CornerReason.AMBIGUOUS, CornerReason.AMBIGUOUS,
                                    CornerReason.FOUND]
    assert not meas.found[:2].any() and np.isnan(meas.uv[:2]).all()
    # with a smaller separation the two dots (4.2 px apart) are told apart
    loose = refine_markers(image, dots + 0.3, cov,
                           config=CornerConfig(separation_gate=1.0, min_separation=3.0))
    assert loose.found.all()
    assert np.hypot(*(loose.uv - dots).T).max() < 0.25


def test_corner_ambiguous_when_two_markers_claim_one_dot():
    image, _ = render(_single_dot((80, 80), [[40.0, 40.0]]), rng=0)
    pred = np.array([[36.0, 40.0], [44.0, 40.0]])
    config = CornerConfig(separation_gate=0.5, min_separation=3.0)
    meas = refine_markers(image, pred, np.tile(4.0 * np.eye(2), (2, 1, 1)), config=config)
    assert meas.reason.tolist() == [CornerReason.AMBIGUOUS, CornerReason.AMBIGUOUS]


def test_corner_reasons_and_borders():
    dots = np.array([[2.6, 40.2], [60.0, 3.3]])  # near the image border
    image, _ = render(_single_dot((64, 64), dots), rng=0)
    pred = np.array([[2.0, 40.0], [60.5, 3.0], [np.nan, 1.0], [70.0, 5.0], [30.0, 30.0]])
    cov = np.tile(np.eye(2), (5, 1, 1))
    cov[2] = np.nan  # not requested anyway
    requested = np.array([True, True, True, True, False])
    meas = refine_markers(image, pred, cov, requested=requested)
    assert meas.reason.tolist() == [CornerReason.FOUND, CornerReason.FOUND,
                                    CornerReason.NOT_REQUESTED, CornerReason.OUTSIDE_IMAGE,
                                    CornerReason.NOT_REQUESTED]
    assert np.hypot(*(meas.uv[:2] - dots).T).max() < 0.3
    empty = refine_markers(image, np.zeros((0, 2)), np.zeros((0, 2, 2)))
    assert empty.uv.shape == (0, 2) and empty.reason.shape == (0,)


def test_corner_input_errors():
    image = np.zeros((32, 32), np.uint8)
    with pytest.raises(InputError, match="non-finite covariance"):
        refine_markers(image, np.array([[5.0, 5.0]]), np.full((1, 2, 2), np.nan))
    with pytest.raises(InputError, match="uint8"):
        refine_markers(image.astype(np.float32), np.zeros((1, 2)), np.ones((1, 2, 2)))
    with pytest.raises(InputError, match=r"\(N, 2, 2\)"):
        refine_markers(image, np.zeros((2, 2)), np.ones((1, 2, 2)))
    with pytest.raises(InputError, match="semi-definite"):
        refine_markers(image, np.array([[5.0, 5.0]]), -np.eye(2)[None])
    with pytest.raises(InputError, match="subpixel"):
        CornerConfig(subpixel="centroid")


def test_refine_click_snaps_to_nearest_dot():
    dots = np.array([[20.3, 24.6], [29.8, 24.1]])
    image, _ = render(_single_dot((48, 48), dots), rng=0)
    one = refine_click(image, [22.0, 23.0])
    assert one.uv.shape == (2,) and bool(one.found)
    assert np.hypot(*(one.uv - dots[0])) < 0.15
    assert abs(float(one.distance) - np.hypot(*(one.uv - [22.0, 23.0]))) < 1e-12
    many = refine_click(image, [[27.0, 25.0], [5.0, 40.0], [60.0, 1.0]], radius=4.0)
    assert many.reason.tolist() == [CornerReason.FOUND, CornerReason.NO_FEATURE,
                                    CornerReason.OUTSIDE_IMAGE]
    assert np.hypot(*(many.uv[0] - dots[1])) < 0.15
    # a click further than the radius from every dot is not snapped
    assert not refine_click(image, [20.3, 32.0], 3.0).found


def test_patches_equal_clipped_fancy_indexing_inside_and_over_the_border():
    from batbench.features.corners import _cut_patches

    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (100, 120), dtype=np.uint8)
    centres = rng.integers(-30, 150, (200, 2))
    offsets = np.arange(-20, 21)
    rows, cols = centres[:, 1, None] + offsets, centres[:, 0, None] + offsets
    expected = image[np.clip(rows, 0, 99)[:, :, None], np.clip(cols, 0, 119)[:, None, :]]
    inside = ((rows[:, 0] >= 0) & (rows[:, -1] < 100) & (cols[:, 0] >= 0) & (cols[:, -1] < 120))
    assert inside.any() and not inside.all()
    np.testing.assert_array_equal(_cut_patches(image, rows, cols), expected)
