"""Real sequences from ../shared/data (skipped with a reason when absent)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import exchange, summary
from meshlab_motion.cli import main
from meshlab_motion.errors import SequenceError
from meshlab_motion.sequence import restore_input_order

pytestmark = pytest.mark.realdata


def test_horse_gallop_counts(horse_dir, capsys):
    assert main(["validate", str(horse_dir), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert (s["frames"], s["vertices"], s["faces"]) == (48, 8431, 16843)
    assert s["frame_order"][:2] == ["0001.obj", "0002.obj"] and s["frame_order"][-1] == "0048.obj"
    assert s["cleaning"]["vertices_after"] == 8431 and s["cleaning"]["faces_after"] == 16843


def test_horse_matches_pymeshlab(horse_dir):
    pymeshlab = pytest.importorskip("pymeshlab")
    anim = exchange.load_sequence(horse_dir, frames="0:48:23")
    ms = pymeshlab.MeshSet()
    for k, name in enumerate(anim.names):
        ms.load_new_mesh(str(horse_dir / name))
        m = ms.current_mesh()
        np.testing.assert_array_equal(anim.frames[k], m.vertex_matrix())
        np.testing.assert_array_equal(anim.faces, m.face_matrix())


def test_cow_numeric_order_and_one_coincident_pair(cow_dir, capsys):
    assert main(["validate", str(cow_dir), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == 204
    assert s["frame_order"] == [f"{k}.obj" for k in range(1, 205)]
    c = s["cleaning"]
    assert c["merged_vertices"] == 1 and c["n_merged_groups"] == 1 and len(c["merged_groups"][0]) == 2
    assert c["unreferenced_vertices"] == 0 and c["degenerate_faces"] == 0
    assert s["vertices"] == 2904 and c["vertices_after"] == 2903
    # the coincident pair is a pinch point: merged, it is the mesh's one non-manifold vertex
    assert s["topology"]["non_manifold_vertices"] == 1 and s["topology"]["connected_components"] == 1


def test_cow_pair_coincides_in_every_frame_and_restores(cow_dir):
    anim = exchange.load_sequence(cow_dir, frames=40)
    raw = exchange.load_sequence(cow_dir, frames=40, clean=False)
    shared = np.flatnonzero(np.bincount(anim.cleaning.to_clean[anim.cleaning.to_clean >= 0]) == 2)
    assert shared.size == 1
    pair = np.flatnonzero(anim.cleaning.to_clean == shared[0])
    assert pair.size == 2
    i, j = pair
    np.testing.assert_array_equal(raw.frames[:, i], raw.frames[:, j])
    np.testing.assert_array_equal(restore_input_order(anim.frames, anim.cleaning), raw.frames)


def test_camel_remeshed_rejected_naming_first_differing_frame(camel_dir, capsys):
    with pytest.raises(SequenceError, match=r"^camel-gallop-02\.off \(frame 2\): connectivity differs from "
                                            r"camel-gallop-01\.off \(frame 1\): \d+ vertices vs 4999$"):
        exchange.load_sequence(camel_dir)
    assert main(["validate", str(camel_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "camel-gallop-02.off (frame 2)" in err[0]


FRAGMENT = Path(__file__).resolve().parents[1] / "docs" / "loading.md"


def fragment_blocks(lang):
    text = FRAGMENT.read_text()
    return re.findall(rf"```{lang}\n(.*?)```", text, re.S)


def test_fragment_validate_examples_match_the_cli(horse_dir, cow_dir, camel_dir, capsys):
    """The `$ meshlab-motion validate ../shared/data/...` blocks show what the command prints."""
    root = Path(__file__).resolve().parents[1]
    checked = 0
    for block in fragment_blocks("text"):
        for m in re.finditer(r"^\$ meshlab-motion validate ([^\s;]+)(.*)\n((?:(?!\$ ).*\n)*)", block, re.M):
            target, expected = m.group(1), m.group(3)
            expected = "\n".join(x for x in expected.splitlines() if x and not x.startswith("exit "))
            code = main(["validate", str((root / target).resolve())])
            out = capsys.readouterr()
            got = (out.out + out.err).strip().replace(str((root / target).resolve()), target)
            assert got == expected.strip(), f"fragment example for {target} is stale"
            assert code == (2 if "error" in expected else 0)
            checked += 1
    assert checked == 3



@pytest.mark.parametrize("name", ["horse-gallop", "cow"])
def test_topology_agrees_with_pymeshlab(name):
    from conftest import shared_sequence

    pymeshlab = pytest.importorskip("pymeshlab")
    anim = exchange.load_sequence(shared_sequence(name), frames=1)
    ours = summary.mesh_topology(anim.faces, anim.n_vertices)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(anim.frames[0], anim.faces.astype(np.int32)))
    pm = ms.get_topological_measures()
    assert ours["connected_components"] == pm["connected_components_number"]
    assert ours["boundary_edges"] == pm["boundary_edges"]
    assert ours["non_manifold_edges"] == pm["non_two_manifold_edges"] == 0
    assert ours["non_manifold_vertices"] == pm["non_two_manifold_vertices"]
