"""The scene's node bookkeeping without a browser: a recording stand-in for viser's client.

What the scene sends is what matters here: the trail goes out in chunks that join (not the
whole trail each frame), a replay keeps one trail node, the funnel box is one node that is
updated, the follow camera sets its position before its look-at point.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim_core.presets import load_preset
from web import wording
from web.columns import COL
from web.scene import FOLLOW_OFFSET, REPLAY_TRAIL_POINTS, SENTENCE_CHARS, SceneView, _segments, start_camera


class Node:
    def __init__(self, log, name, **props):
        self._log, self.name, self.removed = log, name, False
        self.__dict__.update(props)

    def remove(self):
        self.removed = True
        self._log.append(("remove", self.name))


class Scene:
    def __init__(self):
        self.log: list = []
        self.nodes: dict[str, Node] = {}

    def _add(self, kind, name, **props):
        node = Node(self.log, name, **props)
        self.nodes[name] = node
        self.log.append((kind, name))
        return node

    def add_frame(self, name, **kw):
        return self._add("frame", name, **kw)

    def add_mesh_simple(self, name, vertices, faces, **kw):
        return self._add("mesh", name, vertices=vertices, faces=faces, **kw)

    def add_line_segments(self, name, points, **kw):
        return self._add("lines", name, points=points, **kw)

    def add_label(self, name, text, **kw):
        return self._add("label", name, text=text, **kw)

    def add_icosphere(self, name, **kw):
        return self._add("sphere", name, **kw)

    def add_grid(self, name, **kw):
        return self._add("grid", name, **kw)

    def add_box(self, name, **kw):
        return self._add("box", name, **kw)


class Camera:
    def __init__(self):
        self.sets: list = []

    def __setattr__(self, key, value):
        if key != "sets":
            self.sets.append(key)
        object.__setattr__(self, key, value)


class Client:
    def __init__(self):
        self.scene = Scene()
        self.camera = Camera()


def rows_along(n: int, t0: float = 0.0) -> np.ndarray:
    r = np.zeros((n, len(COL)))
    t = t0 + 0.1 * np.arange(n)
    r[:, COL["t"]] = t
    r[:, COL["x"]], r[:, COL["y"]] = t, np.sin(t)
    r[:, COL["x_d"]], r[:, COL["y_d"]] = t + 0.1, np.sin(t)
    for axis in ("x", "y", "psi"):
        r[:, COL[f"ebar_{axis}"]] = r[:, COL[f"elow_{axis}"]] = 1.0
    return r


def test_segments_join_finite_points_and_skip_the_rest():
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [np.nan, 1.0], [1.0, 1.0]])
    segs = _segments(xy, 0.5)
    assert segs.shape == (2, 2, 3) and segs.dtype == np.float32
    assert np.all(segs[:, :, 2] == 0.5)
    assert np.array_equal(segs[0, 1], segs[1, 0])  # consecutive segments share a point
    assert _segments(xy[:1], 0.0) is None


def test_live_trail_goes_out_in_joined_chunks_never_resent():
    client = Client()
    scene = SceneView(client)
    rows = rows_along(50)
    scene.append_trail("ppc", rows[:20])
    scene.append_trail("ppc", rows[:20])  # nothing new: nothing sent
    scene.append_trail("ppc", rows)
    chunks = [client.scene.nodes[n] for k, n in client.scene.log if k == "lines" and "/trail/" in n]
    assert [c.name for c in chunks] == ["/world/ppc/trail/0", "/world/ppc/trail/1"]
    a, b = chunks[0].points, chunks[1].points
    assert len(a) == 19 and len(b) == 30  # 49 segments in all: every row once, plus the joint
    assert np.array_equal(a[-1, 1], b[0, 0])  # the second chunk starts where the first ended


def test_a_replay_keeps_one_thinned_trail_node():
    client = Client()
    scene = SceneView(client)
    scene.append_trail("ppc", rows_along(30))
    big = rows_along(3 * REPLAY_TRAIL_POINTS)
    scene.replace_trail("ppc", big)
    live = [n for n in client.scene.nodes.values() if "/trail/" in n.name and not n.removed]
    assert len(live) == 1
    pts = live[0].points
    assert len(pts) <= REPLAY_TRAIL_POINTS + 1
    assert pts[-1, 1, 0] == pytest.approx(big[-1, COL["x"]])  # ends where the replay is


def test_funnel_box_is_one_node_updated_and_the_camera_sets_position_first():
    client = Client()
    scene = SceneView(client)
    rows = rows_along(5)
    scene.reference_at(rows[2])
    scene.reference_at(rows[4])
    boxes = [n for k, n in client.scene.log if k == "box" and n == "/world/reference/now/funnel"]
    assert boxes == ["/world/reference/now/funnel"]  # created once, then updated in place
    box = client.scene.nodes["/world/reference/now/funnel"]
    # the region is placed relative to the frame at the reference point
    now = client.scene.nodes["/world/reference/now"]
    assert now.position[0] + box.position[0] == pytest.approx(rows[4, COL["x_d"]])
    assert box.dimensions[:2] == pytest.approx((2.0, 2.0))
    # viser moves look_at along with a new position: position must go first
    assert client.camera.sets[-2:] == ["position", "look_at"]
    assert np.allclose(np.subtract(client.camera.position, client.camera.look_at), FOLLOW_OFFSET)


def test_start_camera_looks_at_the_start_of_the_reference():
    sc = load_preset("demo-circle")
    position, look_at = start_camera(sc)
    assert np.allclose(np.subtract(position, look_at), FOLLOW_OFFSET)
    assert look_at[2] == 0.0


def test_funnel_region_nodes_are_created_once_then_updated_in_place():
    client = Client()
    scene = SceneView(client)
    rows = rows_along(5)
    rows[:, COL["e_x"]] = 0.9  # near the upper x bound (1.0)
    for row in rows:
        scene.reference_at(row)
    made = [n for k, n in client.scene.log if "funnel_" in n or "/heading/" in n]
    assert len(made) == len(set(made)) == 4 + 2 + 3  # four edges, two rays, three labels
    assert not [n for k, n in client.scene.log if k == "remove"]
    nodes = client.scene.nodes
    assert nodes["/world/reference/now/funnel_x"].text == "x ±1.00 m"
    assert nodes["/world/reference/now/funnel_psi"].text == "heading ±57 °"
    # the edge the vehicle is near (x's upper bound, edge 0) is red-ish, the opposite green
    near, far = (
        nodes["/world/reference/now/funnel_edge/0"].color,
        nodes["/world/reference/now/funnel_edge/1"].color,
    )
    assert near[0] > 200 and near[1] < 100
    assert tuple(far) == (40, 170, 80)
    edge_x = (
        nodes["/world/reference/now"].position[0] + nodes["/world/reference/now/funnel_edge/0"].position[0]
    )
    assert edge_x == pytest.approx(rows[-1, COL["x_d"]] + 1.0)


def test_a_divergence_turns_the_offending_bound_red_and_writes_the_sentence():
    client = Client()
    scene = SceneView(client)
    row = rows_along(3)[-1].copy()
    row[COL["e_y"]] = -1.2  # past the lower y bound
    scene.reference_at(row)
    scene.mark_divergence(row, "e_y left its funnel at t = 0.20 s")
    nodes = client.scene.nodes
    assert tuple(nodes["/world/reference/now/funnel_edge/3"].color) == (220, 30, 30)  # ("y", -1)
    assert tuple(nodes["/world/reference/now/funnel_edge/2"].color) != (220, 30, 30)
    assert nodes["/world/alarm/sentence"].text == "e_y left its funnel at t = 0.20 s"  # one short line
    assert "/world/alarm/ring" in nodes
    scene.clear_runs()
    assert nodes["/world/alarm/ring"].removed and nodes["/world/alarm/sentence"].removed
    # the region's nodes stay for the next run, which recolours them in place
    assert not nodes["/world/reference/now/funnel_edge/3"].removed
    ok = rows_along(3)[-1]
    scene.reference_at(ok)
    assert tuple(nodes["/world/reference/now/funnel_edge/3"].color) != (220, 30, 30)


def test_the_funnel_region_is_drawn_at_the_scenarios_start_before_any_run_and_kept_across_runs():
    client = Client()
    scene = SceneView(client)
    sc = load_preset("demo-sinusoid")
    scene.draw_reference(sc)
    nodes = client.scene.nodes
    box = nodes["/world/reference/now/funnel"]
    fx = sc.funnel.x
    assert box.dimensions[0] == pytest.approx(fx.ebar0 + fx.elow0)  # the bounds at t = 0
    assert nodes["/world/reference/now/funnel_x"].text == "x " + wording.half_width_text(
        fx.ebar0, fx.elow0, "m"
    )
    made = [n for k, n in client.scene.log if k in ("box", "label")]
    scene.clear_runs()
    scene.draw_reference(sc)  # the next run's view
    scene.reference_at(rows_along(3)[-1])
    assert [n for k, n in client.scene.log if k in ("box", "label")] == made  # nothing made anew


def test_a_long_divergence_sentence_is_wrapped_and_centred_under_the_vehicle():
    client = Client()
    scene = SceneView(client)
    row = rows_along(3)[-1].copy()
    row[COL["e_y"]] = -1.2
    long = (
        "The new controller lost the vehicle after 12 seconds: it began sliding sideways "
        "faster than the controller can correct."
    )
    scene.mark_divergence(row, long)
    label = client.scene.nodes["/world/alarm/sentence"]
    lines = label.text.split("\n")
    assert len(lines) >= 3 and all(len(line) <= SENTENCE_CHARS for line in lines)
    assert " ".join(lines) == long  # every word kept, in order
    assert label.anchor == "top-center"


def test_the_heading_label_is_below_the_box_apart_from_the_x_and_y_labels():
    """A large box: the heading label used to sit at the upper ray's tip, on the y label."""
    client = Client()
    scene = SceneView(client)
    row = rows_along(3)[-1].copy()
    row[COL["ebar_y"]], row[COL["elow_y"]] = 3.0, 2.0
    row[COL["ebar_psi"]], row[COL["elow_psi"]] = 1.5, 0.8
    scene.reference_at(row)
    nodes = client.scene.nodes
    heading, y_label = nodes["/world/reference/now/funnel_psi"], nodes["/world/reference/now/funnel_y"]
    box = nodes["/world/reference/now/funnel"]
    bottom = box.position[1] - box.dimensions[1] / 2
    assert heading.position[1] < bottom  # under the box (its text hangs down from there)
    assert heading.anchor == "top-center"
    assert y_label.position[1] > box.position[1] + box.dimensions[1] / 2  # above the box


def test_the_sideways_gauge_fills_by_the_share_of_k2_used_and_goes_red_when_lost_to_it():
    """Issue 22 item 7: a run lost to the sway mismatch had nothing in the scene to show it
    (every error inside its funnel). The gauge across the paper's law's hull: its ends are
    K2, its fill is X_d2 - v from the middle, towards that side; at the loss it is red, and
    no funnel bound is."""
    client = Client()
    scene = SceneView(client)
    nodes = client.scene.nodes
    row = rows_along(3)[-1].copy()
    row[COL["v"]], row[COL["sway_mismatch"]] = 0.03, -12.5  # X_d2 = -12.47 m/s
    scene.reference_at(row)
    scene.sway_at(row, 50.0)
    fill = nodes["/world/ppc/vehicle/sway/fill"]
    half = nodes["/world/ppc/vehicle/sway/limit/0"].position[1]
    assert fill.dimensions[1] == pytest.approx(0.25 * half) and fill.position[1] < 0  # a quarter, to -y
    assert scene.sway_label == "Sideways: 25% of what the\ncontroller can absorb"  # demo mode's words
    # shown from half of K2 on (at a few percent, in every demo, it crowded the error labels)
    assert nodes["/world/sway_label"].visible is False
    made = len(client.scene.log)
    row[COL["sway_mismatch"]] = -49.8
    scene.sway_at(row, 50.0)
    assert len(client.scene.log) == made  # resized and recoloured in place, nothing made anew
    assert fill.dimensions[1] == pytest.approx(0.996 * half, abs=1e-3)
    assert nodes["/world/sway_label"].visible is True
    scene.set_plain(False)
    assert scene.sway_label is not None and "|X_d2 - v| is 100% of K2 = 50" in scene.sway_label.replace(
        "\n", " "
    )
    scene.mark_divergence(row, "lost", sway=True)
    assert tuple(fill.color) == (220, 30, 30)
    edges = [nodes[f"/world/reference/now/funnel_edge/{k}"].color for k in range(4)]
    assert all(tuple(c) != (220, 30, 30) for c in edges), edges
    scene.clear_runs()  # the next run: the gauge hidden until drawn, its colour by share again
    assert nodes["/world/ppc/vehicle/sway"].visible is False
    row[COL["sway_mismatch"]] = 0.0
    scene.sway_at(row, 50.0)
    assert nodes["/world/ppc/vehicle/sway"].visible is True and tuple(fill.color) != (220, 30, 30)
