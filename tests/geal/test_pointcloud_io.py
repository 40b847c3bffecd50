"""geal.pointcloud_io on big clouds: text and .npy files are read in blocks and down-sampled while
reading (memory for max_points points plus a block, whatever the file's size), the subset does not
depend on the block size or the format, and running out of memory gives a message naming the file."""
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest

from geal import pointcloud_io
from geal.pointcloud_io import load_object


def _cloud(n, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3)).round(4)


def test_a_big_text_cloud_is_read_in_blocks_and_down_sampled_while_reading(tmp_path):
    points = _cloud(600_000)
    path = tmp_path / "big.xyz"
    np.savetxt(path, points, fmt="%.4f")
    size = path.stat().st_size
    tracemalloc.start()
    try:
        loaded = load_object(path, max_points=5_000, seed=7)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # the old reader held every row as Python strings, about 12x the file; now one 1 MB block
    # (numpy's parser takes about 5x that) and the 5,000 kept points
    assert peak < 0.75 * size and peak < 12e6, (peak, size)
    assert loaded.points.shape == (5_000, 3) and loaded.kept_indices.shape == (5_000,)
    assert np.all(np.diff(loaded.kept_indices) > 0)
    np.testing.assert_array_equal(loaded.points, points[loaded.kept_indices].astype(np.float32))
    assert any("600000 points" in notice for notice in loaded.notices)


def test_the_subset_depends_on_the_seed_only_not_on_blocks_or_format(tmp_path, monkeypatch):
    points = _cloud(20_000, seed=1)
    np.savetxt(tmp_path / "c.txt", points, fmt="%.4f")
    np.save(tmp_path / "c.npy", points)
    reference = load_object(tmp_path / "c.npy", max_points=777, seed=3)
    monkeypatch.setattr(pointcloud_io, "TEXT_BLOCK_BYTES", 10_000)  # ~300 rows a block
    monkeypatch.setattr(pointcloud_io, "NPY_BLOCK_ROWS", 101)
    for path in ("c.txt", "c.npy"):
        other = load_object(tmp_path / path, max_points=777, seed=3)
        np.testing.assert_array_equal(other.kept_indices, reference.kept_indices)
        np.testing.assert_array_equal(other.points, reference.points)
    # a cloud read whole (PLY) follows the same rule
    import trimesh
    trimesh.PointCloud(points).export(tmp_path / "c.ply")
    np.testing.assert_array_equal(load_object(tmp_path / "c.ply", max_points=777, seed=3).kept_indices,
                                  reference.kept_indices)
    assert not np.array_equal(load_object(tmp_path / "c.npy", max_points=777, seed=4).kept_indices,
                              reference.kept_indices)


def test_blocks_keep_line_numbers_piad_rows_and_headers(tmp_path, monkeypatch):
    monkeypatch.setattr(pointcloud_io, "TEXT_BLOCK_BYTES", 200)  # a few lines a block
    rows = ["# comment", "", "shape_id class x y z"] + [
        f"s mug {i * 0.01:.2f},{i * 0.02:.2f},{(i % 7) * 0.1:.1f} 0.5" for i in range(300)]
    path = tmp_path / "piad.txt"
    path.write_text("\n".join(rows) + "\n")
    loaded = load_object(path)
    assert loaded.object_class == "mug" and loaded.points.shape == (300, 3) and loaded.kept_indices is None
    assert loaded.points[299, 0] == pytest.approx(2.99)
    rows[250] = "s mug 0.1,inf,0.2 0.5"  # line 251 of the file
    rows[280] = "s mug nan,0,0 0.5"
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(ValueError, match=r"2 point\(s\) with NaN or infinite coordinates \(first on line 251\)"):
        load_object(path)
    rows[250] = "s mug 0.1 0.2"
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(ValueError, match=r"line 251 of .* has no numeric x y z in columns 3-5"):
        load_object(path)


def test_running_out_of_memory_names_the_file(tmp_path):
    # a real MemoryError: a child process whose address space is capped reads a PLY (read whole)
    points = _cloud(400_000)
    import trimesh
    path = tmp_path / "huge.ply"
    trimesh.PointCloud(points).export(path)
    code = (
        "import resource, sys\n"
        "import numpy, trimesh\n"
        "from geal.pointcloud_io import load_object, PointsTooLargeError\n"
        "used = int(open('/proc/self/statm').read().split()[0]) * resource.getpagesize()\n"
        "resource.setrlimit(resource.RLIMIT_AS, (used + 8 * 1024 * 1024, resource.RLIM_INFINITY))\n"
        "try:\n"
        "    load_object(sys.argv[1])\n"
        "except PointsTooLargeError as error:\n"
        "    assert isinstance(error, ValueError)\n"
        "    print('REFUSED', error)\n"
    )
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=300)
    assert "REFUSED --points: ran out of memory reading" in done.stdout, done.stdout + done.stderr[-3000:]
    assert "huge.ply" in done.stdout and "convert the cloud to .npy" in done.stdout


def test_one_predict_run_at_a_time_writes_into_a_folder(tmp_path):
    from geal.pointcloud_io import lock_output_folder

    out = tmp_path / "out"
    # another process holds the folder (a geal predict writing its files) ...
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time\n"
        "from geal.pointcloud_io import lock_output_folder\n"
        "lock = lock_output_folder(sys.argv[1])\n"
        "print('held', flush=True)\n"
        "sys.stdin.readline()\n"), str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RuntimeError, match=r"--out: another geal predict has been writing into .*out"):
            lock_output_folder(out, timeout=0.3)
        holder.stdin.write("\n")
        holder.stdin.flush()
        assert holder.wait(timeout=60) == 0
    finally:
        if holder.poll() is None:
            holder.kill()
    with lock_output_folder(out, timeout=5):  # ... and once it is done, the next run gets it
        pass


def test_a_run_starts_its_own_set_of_files(tmp_path):
    from geal.pointcloud_io import write_scores

    out = tmp_path / "out"
    out.mkdir()
    for name in ("mug_kept_indices.npy", "mug_views.png", "bowl_views.png"):
        (out / name).write_bytes(b"from an earlier run")
    points = _cloud(100).astype(np.float32)
    write_scores(out, "mug", points, np.linspace(0, 1, 100))
    assert sorted(p.name for p in out.iterdir()) == ["bowl_views.png", "mug_scores.npy", "mug_scores.ply"]
    np.testing.assert_array_equal(np.load(out / "mug_scores.npy"), np.linspace(0, 1, 100).astype(np.float32))


def test_an_obj_file_that_is_not_utf8_loads(tmp_path):
    # trimesh guesses the encoding of a non-UTF-8 .obj with charset_normalizer (a declared dependency)
    import trimesh
    text = trimesh.creation.box().export(file_type="obj")
    path = tmp_path / "box.obj"
    path.write_bytes(b"# mod\xe8le export\xe9 par un logiciel ancien\n" + text.encode())
    loaded = load_object(path, num_samples=256)
    assert loaded.source == "mesh" and loaded.points.shape == (256, 3)
    assert np.abs(loaded.points).max() <= 0.5 + 1e-6  # the unit box's surface
