"""polysim batch: one subfolder per asset, a content cache, worker processes, failures contained, Dask."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest
import trimesh

import batch_hooks
from polysim.batch import BatchOptions, run_batch
from polysim.batch.cache import CACHE
from polysim.cli import main
from polysim.commands.reconstruct import ReconstructOptions

FAST = ReconstructOptions(preview=False, formats=("mjcf",), quiet=True)


def _inputs(folder: Path) -> Path:
    """Two boxes and an L (meshes), and a corrupt PLY."""
    folder.mkdir(parents=True)
    trimesh.creation.box((1.0, 0.6, 0.4)).export(folder / "box.obj")
    trimesh.creation.box((0.3, 0.3, 0.9)).export(folder / "post.stl")
    ell = trimesh.boolean.union([trimesh.creation.box((1.0, 0.3, 0.2)),
                                 trimesh.creation.box((0.3, 0.3, 0.8), trimesh.transformations.translation_matrix(
                                     (-0.35, 0, 0.3)))], engine="manifold")
    ell.export(folder / "ell.ply")
    (folder / "broken.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 90\nproperty float x\nend_header\n1\n")
    return folder


def _tree(folder: Path) -> dict[str, bytes]:
    """Every output file's bytes, except the run summaries (they hold timings)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name not in ("batch.json", "batch.md")}


@pytest.mark.slow
def test_batch_caches_reports_the_corrupt_file_and_redoes_only_what_an_option_touches(tmp_path, capsys):
    inputs = _inputs(tmp_path / "in")
    out = tmp_path / "out"
    first = run_batch([inputs], out, BatchOptions(reconstruct=FAST, jobs=2, quiet=True))
    by_name = {r["name"]: r for r in first.records}
    assert sorted(by_name) == ["box", "broken", "ell", "post"]
    assert "broken.ply" in by_name["broken"]["error"] and by_name["broken"]["parts"] is None
    assert [by_name[n]["parts"] for n in ("box", "ell", "post")] == [1, 2, 1]
    assert all(by_name[n]["check"] in ("PASS", "FAIL") and not by_name[n]["cache_hit"] for n in ("box", "ell", "post"))
    assert (out / "ell" / "ell.xml").is_file() and not (out / "broken").exists()
    before = _tree(out)
    second = run_batch([inputs], out, BatchOptions(reconstruct=FAST, jobs=2, quiet=True))
    assert all(r["cache_hit"] for r in second.records)
    assert _tree(out) == before
    assert second.seconds <= 0.5 * first.seconds
    # A manifest changes one item's seed: only that item is recomputed.
    manifest = tmp_path / "items.json"
    manifest.write_text(json.dumps({"items": [{"input": str(inputs / "box.obj"), "seed": 3},
                                              {"input": str(inputs / "post.stl")}]}))
    third = run_batch([manifest], out, BatchOptions(reconstruct=FAST, jobs=1, quiet=True))
    assert [(r["name"], r["cache_hit"]) for r in third.records] == [("box", False), ("post", True)]
    table = (out / "batch.md").read_text()
    assert "| box | 1 |" in table and "| post | 1 |" in table and "hit" in table
    summary = json.loads((out / "batch.json").read_text())
    assert [r["name"] for r in summary["items"]] == ["box", "post"]
    # The command: exit 1 when an item failed, the failure named on stdout.
    assert main(["batch", str(inputs), "-o", str(out), "--jobs", "1", "--no-preview", "--formats", "mjcf",
                 "--quiet"]) == 1
    assert "FAILED broken" in capsys.readouterr().out


@pytest.mark.slow
def test_a_hung_item_times_out_twice_and_a_memory_hog_is_capped_while_the_rest_complete(tmp_path):
    inputs = _inputs(tmp_path / "in")
    for name in ("hang", "hog"):
        os.link(inputs / "box.obj", inputs / f"{name}.obj")
    (inputs / "broken.ply").unlink()
    hung = run_batch([inputs / "hang.obj", inputs / "box.obj"], tmp_path / "o1",
                     BatchOptions(reconstruct=FAST, jobs=2, timeout=90, quiet=True), work=batch_hooks.hang)
    rec = {r["name"]: r for r in hung.records}
    assert rec["hang"]["kind"] == "timeout" and rec["hang"]["attempts"] == 2 and "timed out" in rec["hang"]["error"]
    assert rec["box"]["parts"] == 1
    capped = run_batch([inputs / "hog.obj", inputs / "post.stl"], tmp_path / "o2",
                       BatchOptions(reconstruct=FAST, jobs=1, memory_mb=6000, quiet=True), work=batch_hooks.hog)
    rec = {r["name"]: r for r in capped.records}
    assert rec["hog"]["kind"] == "memory" and rec["hog"]["attempts"] == 2
    assert rec["post"]["parts"] == 1


@pytest.fixture
def cluster():
    import cloudpickle
    from distributed import LocalCluster

    cloudpickle.register_pickle_by_value(batch_hooks)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                      memory_limit=0) as c:
        yield c


@pytest.mark.slow
def test_dask_cluster_gives_the_local_bytes_and_survives_a_killed_worker(tmp_path, cluster):
    inputs = _inputs(tmp_path / "in")
    os.link(inputs / "ell.ply", inputs / "victim.ply")
    local, remote = tmp_path / "local" / "out", tmp_path / "dask" / "out"
    run_batch([inputs], local, BatchOptions(reconstruct=FAST, jobs=2, quiet=True))
    result = {}
    worker = threading.Thread(target=lambda: result.update(run=run_batch(
        [inputs], remote, BatchOptions(reconstruct=FAST, executor="dask", scheduler=cluster.scheduler_address,
                                       quiet=True), work=batch_hooks.killed_once)))
    worker.start()
    marker = remote.parent / "victim.started"
    deadline = time.monotonic() + 600
    while not marker.exists() and worker.is_alive() and time.monotonic() < deadline:
        time.sleep(0.05)  # waiting for the event (the victim's first attempt has started), not a duration
    assert marker.exists()
    os.kill(int(marker.read_text()), signal.SIGKILL)
    worker.join()
    records = result["run"].records
    assert sorted(r["name"] for r in records) == ["box", "broken", "ell", "post", "victim"]
    assert {r["name"]: r["parts"] for r in records if not r["error"]} == {"box": 1, "ell": 2, "post": 1, "victim": 2}
    assert _tree(remote) == _tree(local)  # the same bytes, cache included
    assert not [p for p in (remote / CACHE).iterdir() if p.name.startswith(".staging")]  # nothing half-made
    entries = sorted(p.name for p in (remote / CACHE).iterdir())
    assert len(entries) == len(set(entries)) == 5


def test_inputs_expand_from_folders_globs_and_manifests_with_unique_names(tmp_path):
    from polysim.batch.cache import cache_key
    from polysim.batch.items import expand, item_options
    from polysim.errors import PolysimError

    inputs = _inputs(tmp_path / "in")
    (inputs / "sub").mkdir()
    (inputs / "sub" / "box.off").write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    (inputs / "notes.md").write_text("not an input")
    items = expand([inputs])
    assert [i.name for i in items] == ["box", "broken", "ell", "post", "box_2"]
    assert [i.name for i in expand([str(inputs / "*.obj"), str(inputs / "p*")])] == ["box", "post"]
    manifest = tmp_path / "m.toml"
    manifest.write_text(f'[[items]]\ninput = "{inputs / "ell.ply"}"\nname = "L"\nseed = 4\nformats = "urdf"\n')
    (item,) = expand([manifest])
    options = item_options(FAST, item)
    assert (item.name, options.seed, options.formats, options.preview) == ("L", 4, ("urdf",), False)
    # The key follows the bytes and the effective settings, not the path.
    assert cache_key(item.path, "L", options) == cache_key(item.path, "L", item_options(FAST, item))
    assert cache_key(item.path, "L", options) != cache_key(item.path, "L", FAST)
    assert cache_key(inputs / "box.obj", "x", FAST) != cache_key(inputs / "post.stl", "x", FAST)
    manifest.write_text(f'[[items]]\ninput = "{inputs / "ell.ply"}"\ncolour = "red"\n')
    with pytest.raises(PolysimError, match="unknown option.*colour"):
        expand([manifest])
    with pytest.raises(PolysimError, match="matches no file"):
        expand([str(tmp_path / "nothing*.ply")])
