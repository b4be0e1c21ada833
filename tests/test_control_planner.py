"""Planner, sim placement and the truth check, against closed forms and the synthetic truth.

References: the pinhole closed form of the default set-up (camera 0.57 m above the table looking
straight down, image up = base +x, image right = base −y), forward kinematics of the URDF chain,
and hand-built grasps on a true peduncle.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from jax_compiles import assert_no_recompile

from vinejax.control.planner import STAGES, Planner
from vinejax.errors import InputError
from vinejax.evaluate.truth import check_grasp_on_truth, project_on_polyline
from vinejax.features import Grasp2D, TrussFeatures
from vinejax.geometry import plan_grasp
from vinejax.geometry.plan import plan_grasp_padded
from vinejax.sim.camera import SimTrussCamera
from vinejax.sim.scenes import Reach, place_in_reach, truss_in_reach
from vinejax.synth import generate_truss, shift_truss


def _frame(setup, seed):
    truss = truss_in_reach(seed, setup)
    cam = SimTrussCamera(setup, source=lambda k: truss)
    return cam.get_frame(), truss


#: Sim trusses the whole pipeline plans; their share planned with the grasp clear on the true
#: peduncle must reach SIM_TRUTH_RATE (the pick target is 95 %; misses are grasps a few mm too
#: close to a true junction whose detected position is off, or no space between junctions).
SIM_SEEDS = tuple(range(40))
SIM_TRUTH_RATE = 0.9


@pytest.fixture(scope="module")
def planned(planner, setup):
    """Sim truss 0, planned (asserted), with its frame and truth."""
    frame, truss = _frame(setup, 0)
    res = planner.plan(frame.rgb, frame.depth_m)
    assert res.ok, f"sim truss 0 was not planned: {res.failure} {res.reason}"
    return res, frame, truss


def test_sim_trusses_plan_on_the_truth(planner, setup):
    misses = []
    for seed in SIM_SEEDS:
        frame, truss = _frame(setup, seed)
        res = planner.plan(frame.rgb, frame.depth_m)
        if not res.ok:
            misses.append((seed, f"{res.failure}: {res.reason}"))
            continue
        check = check_grasp_on_truth(res.grasp, truss.truth)
        # Never off the true peduncle, whatever else: a grasp there would pull at fruit.
        assert check.off_stem_mm <= check.tolerances["stem_tol_mm"], (seed, check.reason)
        if not check.ok:
            misses.append((seed, check.reason))
    assert len(misses) <= (1 - SIM_TRUTH_RATE) * len(SIM_SEEDS), misses


def _pinhole_on_plane(setup, xy, height):
    """Base-frame point at pixel xy on z = height for the default straight-down set-up (closed form)."""
    intr = setup.intrinsics
    T = setup.T_base_cam
    assert np.allclose(T[:3, :3], [[0, -1, 0], [-1, 0, 0], [0, 0, -1]])  # the form below assumes it
    d = T[2, 3] - height
    xc, yc = (xy[0] - intr.cx) / intr.fx * d, (xy[1] - intr.cy) / intr.fy * d
    return np.array([T[0, 3] - yc, T[1, 3] - xc, T[2, 3] - d])


def _fingertip_below_tool():
    """From the URDF: how far the finger boxes reach past the tool point along the tool x axis."""
    import yourdfpy

    from vinejax.paths import PX150_URDF

    urdf = yourdfpy.URDF.load(str(PX150_URDF), build_scene_graph=False, load_meshes=False)
    col = urdf.link_map["px150/left_finger_link"].collisions[0]
    tip_x = col.origin[0, 3] + col.geometry.box.size[0] / 2  # fingers_link frame (finger joint at 0)
    tool_x = urdf.joint_map["ee_gripper"].origin[0, 3]
    return tip_x - tool_x


def test_plan_pose_and_joint_targets(planned, planner, setup):
    res, frame, truss = planned
    assert res.ok and res.failure == "" and set(res.targets) == set(STAGES)
    h = setup.peduncle_z_m
    # The grasp pixel's ray meets the stem plane at (x, y); the tool point sits above the stem so
    # the fingertips end finger_depth below its underside (the clearance test's assumption).
    g = planner.gripper
    tip_z = h - 1e-3 * (g.stem_width_mm / 2 + g.finger_depth_mm)
    expected = _pinhole_on_plane(setup, res.grasp.xy, h) + [0, 0, tip_z + _fingertip_below_tool() - h]
    np.testing.assert_allclose(res.pose.position, expected, atol=1e-3)
    assert res.depth_source == "depth"
    # FK of every joint target: tool at its position, pointing straight down, fingers closing
    # along the planned closing direction (tool y axis, modulo pi: the gripper is symmetric).
    q = np.stack([res.targets[s] for s in STAGES]).astype(np.float32)
    T = np.asarray(planner.chain.fk(q), float)
    for i, s in enumerate(STAGES):
        np.testing.assert_allclose(T[i, :3, 3], res.positions[s], atol=2e-3)
        assert T[i, :3, 0] @ np.array([0, 0, -1.0]) > math.cos(0.035)  # tool x axis down
        lo, hi = np.asarray(planner.chain.lower), np.asarray(planner.chain.upper)
        assert np.all(q[i] >= lo - 1e-6) and np.all(q[i] <= hi + 1e-6)
    y_tool = T[1, :3, 1]
    diff = math.remainder(math.atan2(y_tool[1], y_tool[0]) - res.pose.closing_angle, math.pi)
    assert abs(diff) < 0.04
    np.testing.assert_allclose(res.positions["pre_grasp"] - res.positions["grasp"],
                               [0, 0, planner.motion.approach_m], atol=1e-6)
    assert set(res.timing_ms) >= {"detect", "grasp", "lift", "ik", "total"}


def test_depth_and_nominal_height_agree(planned, planner):
    res, frame, _ = planned
    nominal = planner.plan(frame.rgb, None)
    assert nominal.depth_source == "nominal"
    np.testing.assert_allclose(nominal.pose.position, res.pose.position, atol=1e-3)


def test_no_recompile_after_warmup(planner, setup):
    frames = [_frame(setup, s)[0] for s in (1, 2, 4)]  # different tomato and junction counts
    # A truss with no clear spot: the winners-only pass cannot settle it and re-scores it in
    # full, in the shape the warm-up compiled.
    o, ppm = np.array([600.0, 360.0]), 2.0
    ped = o + np.linspace(0.0, 80.0, 50)[:, None] * ppm * np.array([1.0, 0.0])
    blocked = TrussFeatures(ppm, o + np.array([[35.0, 25.0], [35.0, -25.0]]) * ppm, np.full(2, 50.0), ped,
                            o + np.array([[20.0, 0.0], [50.0, 0.0]]) * ppm)
    with assert_no_recompile("the warm-up"):
        for f in frames:
            planner.plan(f.rgb, f.depth_m)
            planner.plan(f.rgb, None)
        fallback = plan_grasp_padded(blocked)
    full = plan_grasp(blocked)
    assert fallback.found and fallback.extra["clear"] is False and full.extra["clear"] is False
    np.testing.assert_allclose(fallback.xy, full.xy, atol=1e-3)


def test_unreachable_grasp_is_a_planning_failure(planned, setup):
    res, frame, _ = planned
    far = replace(setup, T_base_cam=setup.T_base_cam.copy())
    far.T_base_cam[0, 3] += 0.35  # the same image seen 35 cm further out: out of reach
    p = Planner(setup=far)
    out = p.plan(frame.rgb, None)
    assert not out.ok and out.failure == "planning" and "unreachable" in out.reason
    assert out.targets  # the best IK attempt is kept for the log


def test_vision_failure_and_bad_input(planner, setup):
    intr = setup.intrinsics
    blank = np.zeros((intr.height, intr.width, 3), np.uint8)
    blank[..., 2] = 180  # an empty blue belt
    out = planner.plan(blank)
    assert not out.ok and out.failure == "vision"
    with pytest.raises(InputError):
        planner.plan(blank[..., 0])
    with pytest.raises(InputError):
        planner.plan(blank[:100])
    with pytest.raises(InputError):
        planner.plan(blank, np.zeros((10, 10)))


# --- truth check and placement --------------------------------------------------------------

def _straight_truth(ppm=2.0):
    """A horizontal peduncle y = 100 from x = 0 to 400 px, junctions at x = 100, 200, 300."""
    xs = np.linspace(0, 400, 81)
    return TrussFeatures(px_per_mm=ppm, centers=np.array([[200.0, 160.0]]), radii=np.array([40.0]),
                         peduncle=np.stack([xs, np.full_like(xs, 100.0)], 1),
                         junctions=np.array([[100.0, 100.0], [200.0, 100.0], [300.0, 100.0]]))


def test_truth_check_cases():
    t = _straight_truth()
    across = math.pi / 2  # closing across a horizontal stem
    assert check_grasp_on_truth(Grasp2D(True, np.array([150.0, 100.0]), across), t).ok
    ok = check_grasp_on_truth(Grasp2D(True, np.array([150.0, 102.0]), across), t)
    assert ok.ok and ok.off_stem_mm == pytest.approx(1.0) and ok.junction_clearance_mm == pytest.approx(25.0)
    assert not check_grasp_on_truth(Grasp2D(True, np.array([150.0, 110.0]), across), t).ok  # 5 mm off
    assert not check_grasp_on_truth(Grasp2D(True, np.array([50.0, 100.0]), across), t).ok   # end side
    assert not check_grasp_on_truth(Grasp2D(True, np.array([205.0, 100.0]), across), t).ok  # 2.5 mm from junction
    assert not check_grasp_on_truth(Grasp2D(True, np.array([150.0, 100.0]), 0.0), t).ok     # along the stem
    assert check_grasp_on_truth(Grasp2D(True, np.array([150.0, 100.0]), across - math.radians(40)), t).ok
    assert not check_grasp_on_truth(Grasp2D(True, np.array([150.0, 100.0]), across - math.radians(50)), t).ok
    tight = check_grasp_on_truth(Grasp2D(True, np.array([150.0, 100.0]), across - math.radians(15)), t,
                                 angle_tol_deg=10.0)
    assert not tight.ok and tight.to_json()["tolerances"]["angle_tol_deg"] == 10.0
    assert not check_grasp_on_truth(Grasp2D(False), t).ok


def test_projection_on_polyline():
    poly = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    d, s, tangent = project_on_polyline(poly, np.array([12.0, 4.0]))
    assert d == pytest.approx(2.0) and s == pytest.approx(14.0)
    np.testing.assert_allclose(tangent, [0.0, 1.0])


def test_place_in_reach_moves_image_and_truth(setup):
    truss = generate_truss(11, px_per_mm=1.7)
    reach = Reach()
    placed = place_in_reach(truss, setup, np.random.default_rng(0), reach)
    assert placed is not None
    dx, dy = placed.truth.extra["shift_px"]
    # the image moved with the truth: a truss pixel is found at its shifted place
    ys, xs = np.nonzero(truss.stem_mask)
    np.testing.assert_array_equal(placed.image[ys + dy, xs + dx], truss.image[ys, xs])
    np.testing.assert_allclose(placed.truth.peduncle, truss.truth.peduncle + (dx, dy))
    # the peduncle point nearest the centre of mass lies in the reach ring (closed-form lifting)
    _, s, _ = project_on_polyline(placed.truth.peduncle, placed.truth.com)
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(placed.truth.peduncle, axis=0), axis=1))])
    anchor = np.array([np.interp(s, arc, placed.truth.peduncle[:, i]) for i in range(2)])
    p = _pinhole_on_plane(setup, anchor, setup.peduncle_z_m)
    assert reach.target_m[0] - 0.01 <= math.hypot(p[0], p[1]) <= reach.target_m[1] + 0.01
    on = placed.stem_mask | placed.tomato_mask
    ys, xs = np.nonzero(on)
    assert xs.min() >= reach.margin_px - 1 and xs.max() < setup.intrinsics.width - reach.margin_px + 1
    assert shift_truss(truss, 0, 0).image is not truss.image  # a copy, never the caller's array


def test_stored_truss_round_trip(setup, tmp_path):
    from vinejax.sim.scenes import load_truss, save_truss

    truss = truss_in_reach(5, setup)
    save_truss(truss, tmp_path / "t")
    back = load_truss(tmp_path / "t")
    np.testing.assert_array_equal(back.image, truss.image)
    np.testing.assert_array_equal(back.stem_mask, truss.stem_mask)
    np.testing.assert_array_equal(back.tomato_mask, truss.tomato_mask)
    np.testing.assert_allclose(back.truth.peduncle, truss.truth.peduncle)
    with pytest.raises(InputError, match="exists"):
        save_truss(truss, tmp_path / "t")
    with pytest.raises(InputError, match="missing"):
        load_truss(tmp_path / "nothing")


def test_attached_branch_filter():
    from vinejax.control.planner import attached_branches, features_for_grasp

    t = _straight_truth(ppm=2.0)
    pedicel = np.array([[150.0, 104.0], [150.0, 140.0]])  # starts 2 mm from the peduncle
    sepal = np.array([[200.0, 150.0], [210.0, 170.0]])    # 25 mm away, on a tomato
    t.branches = [pedicel, sepal]
    kept = attached_branches(t, tol_mm=3.0)
    assert len(kept) == 1 and np.array_equal(kept[0], pedicel)
    assert features_for_grasp(t, "all").branches == t.branches
    assert len(features_for_grasp(t, "attached").branches) == 1
    with pytest.raises(InputError):
        features_for_grasp(t, "some")
    with pytest.raises(InputError):
        Planner(branch_filter="some")


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_the_control_loop_and_plan_grasp_choose_the_same_grasp(seed):
    """One planning rule: the Planner's fixed-shape winners-only call and ``plan_grasp`` (the
    whole candidate set) agree on synthetic trusses."""
    truth = generate_truss(seed=seed).truth
    a, b = plan_grasp_padded(truth), plan_grasp(truth)
    assert a.found == b.found and a.reason == b.reason
    if a.found:
        np.testing.assert_allclose(a.xy, b.xy, atol=1e-3)
        assert abs(a.angle - b.angle) < 1e-4 and a.opening_mm == b.opening_mm
