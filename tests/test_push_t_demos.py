"""Push-T demo and trial analysis: pushes, faces and switches read from frames; the consistency probe;
the failure classes of trials."""

import numpy as np
import shapely

from lcdp.datagen.push_t_demos import consistency, demo_stats, pushes

# The T's footprint in its body frame (the scene's: a 12 cm bar on a 9 cm stem, 3 cm thick).
T = shapely.union_all([shapely.box(-0.06, 0.015, 0.06, 0.045), shapely.box(-0.015, -0.075, 0.015, 0.015)])
RADIUS = 0.015


def frames(pusher_path, pose=(0.0, 0.0, 0.0)):
    path = np.asarray(pusher_path, dtype=float)
    return np.column_stack([np.tile(pose, (len(path), 1)), path])


def test_two_pushes_on_two_faces_are_one_switch():
    below_stem = [0.0, -0.075 - RADIUS]  # touching the stem's end
    above_bar = [0.0, 0.045 + RADIUS]  # touching the bar's top
    away = [0.0, -0.2]
    path = [away] * 3 + [below_stem] * 5 + [away] * 4 + [[0.1, 0.2]] * 3 + [above_bar] * 5 + [[0.1, 0.2]] * 2
    runs = pushes(frames(path), T, RADIUS)
    assert [(s, e) for s, e, _ in runs] == [(3, 8), (15, 20)]
    assert runs[0][2] != runs[1][2]
    assert demo_stats(frames(path), T, RADIUS) == {"frames": 22, "pushes": 2, "switches": 1, "contact_frames": 10}
    # the same contacts on a T turned by 90 degrees: the pusher touches it in its own frame's places
    turned = frames([[-y, x] for x, y in path], pose=(0.0, 0.0, np.pi / 2))
    assert [(s, e, f) for s, e, f in pushes(turned, T, RADIUS)] == [(s, e, f) for s, e, f in runs]


def test_consistency_tells_a_consistent_expert_from_one_that_switches_faces():
    rng = np.random.default_rng(0)
    below_stem, above_bar = [0.0, -0.075 - RADIUS], [0.0, 0.045 + RADIUS]
    start = [0.0, -0.2]

    def demo(target):  # a few frames at the start (nearly the same in every demo), then a push on `target`
        path = np.vstack([np.tile(start, (4, 1)) + rng.normal(0, 1e-4, (4, 2)), [target] * 5])
        return {"state": frames(path), "action": np.vstack([path[1:], path[-1:]])}

    goal = (0.5, 0.5, 0.0)
    same = consistency([demo(below_stem) for _ in range(4)], T, RADIUS, goal)
    mixed = consistency([demo(below_stem if k % 2 else above_bar) for k in range(4)], T, RADIUS, goal)
    assert same["near"]["away_from_goal"]["free_pairs"] > 0
    assert same["near"]["away_from_goal"]["next_face_differs"] == 0.0
    assert mixed["near"]["away_from_goal"]["next_face_differs"] > 0.3


def test_failed_trials_are_classified_from_their_step_logs():
    from lcdp.datagen.experts.push_t import scene_push_model
    from lcdp.envs import make_scene
    from lcdp.eval.experiments.push_t_failures import classify

    scene = make_scene("push-t", cameras=False)
    model = scene_push_model(scene, 1.0)
    gx, gy, gyaw = scene.goal_pose
    t = np.arange(0, 60.1, 0.1)
    record = {"trial": 0, "task_success": False, "failure_reason": "timeout"}

    def log(pose, pusher):
        return {"t": t, "state": np.column_stack([np.tile(pose, (len(t), 1)), pusher])}

    far = np.tile([0.3, -0.2], (len(t), 1))
    assert classify(log((0.1, -0.1, 0.0), far), record, scene, model)["class"] == "never_contact"
    near_pose = (gx + 0.004, gy, gyaw)  # a 4 mm offset: above 0.8 but below 0.95 coverage
    c, s = np.cos(gyaw), np.sin(gyaw)
    stem_end = np.array([gx, gy]) + np.array([[c, -s], [s, c]]) @ [0.0, -0.075 - 0.015]
    touching = np.arange(len(t)) % 40 < 10  # a touch every 4 s, never moving the T
    tapping = np.where(touching[:, None], stem_end, stem_end + [[0.0, -0.05]] @ np.array([[c, s], [-s, c]]))
    trial = classify(log(near_pose, tapping), record, scene, model)
    assert 0.8 <= trial["max_coverage"] < 0.95
    assert trial["class"] == "near_oscillating" and trial["late_pushes"] >= 3
    once = np.where((t < 3.0)[:, None], stem_end, far)  # one early touch, then at rest away from the T
    resting = classify(log(near_pose, once), record, scene, model)
    assert resting["class"] == "near_stalled"
