"""Normals that Blender's own rule does not give: area-weighted ones (the Weighted Normal modifier) and
custom ones are found per normal (``sequence.with_custom_normals``), rebuilt from moved positions by
their rule (a custom normal turns with its reference corner's local frame), stored by the codec (part 8
of the ATTRIBUTES section) and written back exactly by a writer of unchanged positions (issue 18:
``clean`` changed them by up to 2.8 degrees)."""

from __future__ import annotations

import dataclasses

import numpy as np
from meshes import obj_text, quad_grid

from meshlab_motion import exchange
from meshlab_motion.codec.attributes import (
    decode_surface,
    encode_surface,
    octahedral_decode,
    octahedral_encode,
    surface_info,
)
from meshlab_motion.sequence import (
    CUSTOM_NORMAL_DEGREES,
    RULE_ANGLE,
    RULE_AREA,
    RULE_LOCAL,
    Surface,
    _rule_normals,
    normal_angles,
    recompute_normals,
    with_custom_normals,
)

NX, NY, F = 6, 4, 4


def bent_grid():
    """Quads of unequal widths (so area and angle weights differ), bent more in every frame; smooth
    (one normal per vertex). Returns ``frames (F, N, 3)`` and the surface (normals: zeros)."""
    V, quads = quad_grid(NX, NY)
    V[:, 0] = (V[:, 0] / (NX - 1)) ** 1.7 * 2.0
    V[:, 1] = (V[:, 1] / (NY - 1)) ** 1.3
    frames = np.repeat(V[None], F, axis=0)
    for k in range(F):
        frames[k, :, 2] = (0.4 + 0.3 * k) * V[:, 0] ** 2 * (1.0 + 0.5 * V[:, 1])
    corners = quads.ravel()
    s = Surface(face_sizes=np.full(quads.shape[0], 4), face_corners=corners,
                normals=np.zeros((V.shape[0], 3)),
                normal_index=corners)
    return frames, s


def test_area_weighted_normals_get_their_rule_and_follow_the_mesh():
    frames, s = bent_grid()
    area = np.stack([_rule_normals(f, s, RULE_AREA) for f in frames])
    angle = np.stack([_rule_normals(f, s, RULE_ANGLE) for f in frames])
    assert normal_angles(area, angle).max() > 1.0  # the fixture tells the rules apart
    given = dataclasses.replace(s, normals=area[0], normal_frames=area)
    found = with_custom_normals(frames, given)
    assert (found.normal_rule == RULE_AREA).sum() >= 4 and found.normal_local is None
    for k in range(F):  # rule 1 exactly; rule 0 where it is within the threshold
        ang = normal_angles(recompute_normals(frames[k], found), area[k])
        assert ang.max() <= CUSTOM_NORMAL_DEGREES and ang[found.normal_rule == RULE_AREA].max() < 1e-5
    # a file with static normals (one pose): frame 1 decides
    static = with_custom_normals(frames, dataclasses.replace(s, normals=area[0]))
    assert normal_angles(recompute_normals(frames[0], static), area[0]).max() <= CUSTOM_NORMAL_DEGREES
    # Blender's own rule everywhere: nothing to store
    assert with_custom_normals(frames, dataclasses.replace(s, normals=angle[0])).normal_rule is None


def test_custom_normals_turn_with_the_surface():
    frames, s = bent_grid()
    rng = np.random.default_rng(18)
    base = _rule_normals(frames[0], s, RULE_ANGLE)
    custom = base + rng.normal(scale=0.4, size=base.shape)
    custom /= np.linalg.norm(custom, axis=1, keepdims=True)
    found = with_custom_normals(frames[:1], dataclasses.replace(s, normals=custom))
    assert (found.normal_rule == RULE_LOCAL).all()
    assert normal_angles(recompute_normals(frames[0], found), custom).max() < 1e-6
    # a rigid motion of any frame turns them with it
    a = 0.7
    rot = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    moved = frames[0] @ rot.T + [1.0, -2.0, 0.5]
    assert normal_angles(recompute_normals(moved, found), custom @ rot.T).max() < 1e-6


def test_codec_stores_rules_and_custom_normals():
    frames, s = bent_grid()
    base = _rule_normals(frames[0], s, RULE_ANGLE)
    custom = base.copy()
    custom[::3] += [0.3, -0.2, 0.0]  # every third one custom, the others Blender's
    custom /= np.linalg.norm(custom, axis=1, keepdims=True)
    found = with_custom_normals(frames[:1], dataclasses.replace(s, normals=custom))
    assert set(np.unique(found.normal_rule)) == {RULE_ANGLE, RULE_LOCAL}
    buf = encode_surface(found, frames.shape[1])
    back = decode_surface(buf, found.triangles()[0], frames.shape[1], 1)
    np.testing.assert_array_equal(back.normal_rule, found.normal_rule)
    local = found.normal_rule == RULE_LOCAL
    assert normal_angles(back.normal_local[local], found.normal_local[local]).max() < 0.004
    assert np.isnan(back.normal_local[~local]).all()
    assert normal_angles(recompute_normals(frames[2], back), recompute_normals(frames[2], found)).max() < 0.01
    counts = {"corner angle": int((~local).sum()), "local frame": int(local.sum())}
    assert surface_info(buf)["normal_rules"] == counts
    # without custom normals the part is not written
    plain = encode_surface(dataclasses.replace(s, normals=base), frames.shape[1])
    assert "normal_rules" not in surface_info(plain)


def test_octahedral_coordinates_round_trip_within_their_precision():
    rng = np.random.default_rng(7)
    n = rng.normal(size=(2000, 3))
    n = np.vstack([n, np.eye(3), -np.eye(3)])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    q = octahedral_encode(n)
    assert q.min() >= 0 and q.max() < 1 << 16
    assert normal_angles(octahedral_decode(q), n).max() < 0.004


def test_written_back_exactly_when_positions_do_not_move(tmp_path):
    """An OBJ sequence with custom normals that differ per frame: loading and writing it unmoved (what
    ``clean`` does) writes every frame's ``vn`` values as read; moved, they follow their rules."""
    frames, s = bent_grid()
    rng = np.random.default_rng(3)
    polys = s.face_corners.reshape(-1, 4).tolist()
    src = tmp_path / "src"
    src.mkdir()
    given = []
    for k in range(F):
        n = _rule_normals(frames[k], s, RULE_ANGLE) + rng.normal(scale=0.2, size=(frames.shape[1], 3))
        n = np.round(n / np.linalg.norm(n, axis=1, keepdims=True), 4)
        given.append(n)
        (src / f"{k + 1}.obj").write_text(obj_text(frames[k], polys, normals=n, normal_index=polys))
    anim = exchange.load_sequence(src)
    assert anim.polygons.normal_frames is not None and (anim.polygons.normal_rule == RULE_LOCAL).any()
    exchange.write_sequence(tmp_path / "out", anim, layout="cleaned")
    for k in range(F):
        text = (tmp_path / "out" / f"{k + 1}.obj").read_text()
        lines = [ln for ln in text.splitlines() if ln.startswith("vn ")]
        vn = np.array([[float(x) for x in ln.split()[1:]] for ln in lines])
        np.testing.assert_array_equal(vn, given[k])


def test_clean_keeps_custom_normals_when_a_polygon_is_split(tmp_path):
    """A non-planar pentagon whose middle fan triangle repeats an earlier triangle: the cleaning keeps
    the pentagon's other two triangles, so vertex b's reference corner moves from the pentagon to a
    triangle with another plane. Its custom normal, re-expressed in the cleaned layout, still turns
    with the surface (it came back 29 degrees off before)."""
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.3], [1.5, 1.0, 0.0], [0.5, 1.8, 0.4], [-0.5, 1.0, 0.0]])
    polys = [[0, 2, 3], [0, 1, 2, 3, 4]]
    rng = np.random.default_rng(11)
    n = np.array([0.0, 0.0, 1.0]) + rng.normal(scale=0.4, size=(5, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    path = tmp_path / "1.obj"
    path.write_text(obj_text(V, polys, normals=n, normal_index=polys))
    anim = exchange.load_sequence(path)
    assert anim.cleaning.counts["duplicate_faces"] == 1
    assert anim.polygons.normal_rule[1] == RULE_LOCAL
    a = 0.9
    rot = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    exchange.write_sequence(tmp_path / "out", anim, anim.frames @ rot.T, layout="cleaned")
    text = (tmp_path / "out" / "1.obj").read_text()
    assert text.count("\nf ") == 3  # the triangle and the pentagon's two kept triangles
    vn = np.array([[float(x) for x in ln.split()[1:]] for ln in text.splitlines() if ln.startswith("vn ")])
    assert normal_angles(vn, n @ rot.T).max() < 1e-4
