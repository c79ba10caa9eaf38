"""Sweeps on Dask distributed (the mi_sdf[cluster] extra), against a real
local cluster of two worker processes: frames independent of the number
of workers, a worker killed in the middle of a sweep, an unreachable
scheduler, and the message when the extra is missing."""

import gc
import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

distributed = pytest.importorskip("distributed")

import mi_sdf  # noqa: E402
from mi_sdf.apps.sweep import NO_DASHBOARD, Sweep, SweepError, render_frame  # noqa: E402
from sweep_scene import tree, write_scene  # noqa: E402

RADIUS = "ball.root.radius"
MI_SDF = os.path.join(os.path.dirname(sys.executable), "mi-sdf")


@pytest.fixture(scope="module")
def cluster():
    """Two worker processes (one thread each), as --workers 2 starts them."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  **NO_DASHBOARD) as c:
        yield c


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """One scene file for every test here, each rendered as ``SIZE`` at
    ``SPP`` spp: the cluster's workers load it once and keep it."""
    return write_scene(tmp_path_factory.mktemp("scene"))


# 48x48 pixels at 32 spp: several Dr.Jit blocks per pass, where a
# multi-threaded pool splats the film's Gaussian filter in varying order.
SIZE, SPP = (48, 48), 32


def _bytes(paths):
    return [open(p, "rb").read() for p in paths]


@pytest.mark.slow
def test_frames_are_the_same_bits_on_one_worker_or_two(tmp_path, cluster, scene):
    two = tmp_path / "two"
    run = subprocess.run([MI_SDF, "sweep", str(scene), "--set", f"{RADIUS}=0.4:0.8:4",
                          "-o", str(two), "--spp", str(SPP), "--resolution", "48x48",
                          "--cluster", cluster.scheduler_address],
                         capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stderr
    workers = {line.rsplit(" on ", 1)[1] for line in run.stderr.splitlines() if " on " in line}
    assert workers == set(cluster.scheduler_info["workers"])  # both rendered frames
    one = mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 4)}, tmp_path / "one", spp=SPP,
                       resolution=SIZE, workers=1)
    assert _bytes(one) == _bytes(sorted(str(p) for p in two.glob("*.exr")))
    assert (two / "ball_sweep.json").read_text() == (tmp_path / "one" / "ball_sweep.json"
                                                     ).read_text()


@pytest.mark.slow
def test_a_worker_killed_in_the_middle_of_a_sweep_costs_nothing_but_time(tmp_path, cluster,
                                                                        scene):
    out = tmp_path / "frames"
    settings = {RADIUS: (0.3, 0.9, 8)}
    sweep = {}
    runner = threading.Thread(target=lambda: sweep.update(paths=mi_sdf.sweep(
        scene, settings, out, spp=SPP, resolution=SIZE, cluster=cluster.scheduler_address)))
    runner.start()
    victim = None
    with distributed.Client(cluster.scheduler_address) as client:
        deadline = time.time() + 120
        while victim is None and time.time() < deadline and runner.is_alive():
            if list(out.glob("*.exr")):  # the sweep is under way: kill a busy worker
                busy = client.run(lambda dask_worker: [
                    str(ts.key) for ts in dask_worker.state.executing])
                for address, keys in busy.items():
                    if keys:
                        victim = address, keys[0], client.run(os.getpid,
                                                              workers=[address])[address]
                        os.kill(victim[2], signal.SIGKILL)
                        break
            time.sleep(0.02)
        runner.join(180)
        assert victim is not None, "no worker was busy with a frame while the sweep ran"
        assert victim[1].startswith("mi-sdf-ball-")  # it was rendering a frame
        with pytest.raises(ProcessLookupError):
            os.kill(victim[2], 0)
        client.wait_for_workers(2, timeout=60)  # the nanny started another one
    assert not runner.is_alive() and len(sweep["paths"]) == 8
    # Every frame is complete and the one a single worker renders; nothing partial.
    plan = Sweep(scene, settings, str(tmp_path / "reference"), spp=SPP, resolution=SIZE)
    for frame in plan.frames:
        render_frame(plan.spec, frame, plan.spp, plan.seed, threads=1)
    assert _bytes(sweep["paths"]) == _bytes(f.exr for f in plan.frames)
    assert tree(out) == sorted([os.path.basename(p) for p in sweep["paths"]]
                               + [os.path.basename(f.png) for f in plan.frames]
                               + ["ball_sweep.json"])


@pytest.mark.slow
def test_an_unreachable_scheduler_fails_within_seconds_and_writes_nothing(tmp_path, scene):
    import socket
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    start = time.time()
    run = subprocess.run([MI_SDF, "sweep", str(scene), "--set", f"{RADIUS}=0.4:0.8:2",
                          "-o", str(tmp_path / "frames"),
                          "--cluster", f"tcp://127.0.0.1:{port}"],
                         capture_output=True, text=True, timeout=120)
    assert time.time() - start < 30
    assert run.returncode == 2
    assert len(run.stderr.splitlines()) == 1, run.stderr
    assert run.stderr.startswith(f"mi-sdf: error: {scene}: --cluster tcp://127.0.0.1:{port}: "
                                 f"no Dask scheduler answered within 5 s")
    assert not (tmp_path / "frames").exists()


@pytest.mark.slow
def test_without_the_extra_the_command_names_it(tmp_path, scene):
    blocker = tmp_path / "no_dask" / "distributed"
    blocker.mkdir(parents=True)
    (blocker / "__init__.py").write_text("raise ImportError('no module named distributed')\n")
    env = dict(os.environ, PYTHONPATH=str(blocker.parent))
    run = subprocess.run([MI_SDF, "sweep", str(scene), "--set", f"{RADIUS}=0.4:0.8:2",
                          "-o", str(tmp_path / "frames"), "--workers", "2"],
                         capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 2
    assert run.stderr == (f"mi-sdf: error: {scene}: --workers needs Dask distributed, an "
                          f"optional extra of mi_sdf: pip install 'mi_sdf[cluster]'\n")
    assert not (tmp_path / "frames").exists()


def _sweep_in_a_thread(*args, **kwargs):
    """Start ``mi_sdf.sweep(*args, **kwargs)`` in a daemon thread (a sweep
    that hangs is left behind, not waited for); returns the thread and a
    dict that gets the sweep's exception under "error"."""
    result = {}

    def run():
        try:
            mi_sdf.sweep(*args, **kwargs)
        except Exception as e:
            result["error"] = e
    runner = threading.Thread(target=run, daemon=True)
    runner.start()
    return runner, result


def _wait_for_a_frame(out, runner):
    """Until the sweep in ``runner`` has written a frame into ``out`` (at
    most two minutes, or until it ends)."""
    deadline = time.time() + 120
    while not list(out.glob("*.png")) and time.time() < deadline and runner.is_alive():
        time.sleep(0.05)


@pytest.fixture(scope="module")
def empty():
    """A scheduler without workers (tests add and remove them)."""
    with distributed.LocalCluster(n_workers=0, threads_per_worker=1, processes=True,
                                  **NO_DASHBOARD) as c:
        yield c


@pytest.mark.slow
def test_a_scheduler_without_workers_fails_after_the_timeout_and_writes_nothing(tmp_path,
                                                                               scene, empty):
    start = time.time()
    run = subprocess.run([MI_SDF, "sweep", str(scene), "--set", f"{RADIUS}=0.4:0.8:2",
                          "-o", str(tmp_path / "frames"), "--cluster", empty.scheduler_address,
                          "--worker-timeout", "2"], capture_output=True, text=True, timeout=120)
    assert time.time() - start < 60
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    address = empty.scheduler_address
    assert run.stderr.splitlines() == [
        f"sweep: --cluster {address}: the scheduler has no workers; waiting up to 2 s for one "
        f"(--worker-timeout)",
        f"mi-sdf: error: {scene}: --cluster {address}: the scheduler has no workers, and none "
        f"joined within 2 s; start some (dask worker {address} --nthreads 1), or wait longer "
        f"with --worker-timeout"]
    assert not (tmp_path / "frames").exists()


@pytest.mark.slow
def test_a_sweep_whose_workers_all_leave_fails_after_the_timeout_keeping_its_frames(
        tmp_path, scene, empty):
    empty.scale(1)
    with distributed.Client(empty.scheduler_address) as client:
        client.wait_for_workers(1, timeout=60)
    out = tmp_path / "frames"
    runner, result = _sweep_in_a_thread(scene, {RADIUS: (0.3, 0.9, 8)}, out, spp=SPP,
                                        resolution=SIZE, cluster=empty.scheduler_address,
                                        worker_timeout=2)
    _wait_for_a_frame(out, runner)
    empty.scale(0)  # every worker leaves, in the middle of the sweep
    runner.join(90)
    assert not runner.is_alive(), "the sweep waited on after its workers left"
    message = str(result["error"])
    assert isinstance(result["error"], SweepError)
    assert re.fullmatch(rf"--cluster {empty.scheduler_address}: the scheduler lost every "
                        rf"worker, and none joined within 2 s; the \d frames this run wrote "
                        rf"are kept: run the sweep again to resume", message), message
    done = sorted(p.name for p in out.glob("*.exr"))
    assert 1 <= len(done) < 8
    assert tree(out) == sorted(done + [n.replace(".exr", ".png") for n in done]
                               + ["ball_sweep.json"])  # complete frames, nothing partial


@pytest.mark.slow
def test_a_worker_that_leaves_after_its_frame_finished_ends_the_sweep_too(
        tmp_path, scene, empty, monkeypatch):
    """The worker holding a finished frame's result leaves before the
    sweep gathers it (here: as soon as the sweep has seen the frame
    finish): Dask would render the frame again, which needs a worker, and a
    gather without a timeout waited for one forever."""
    empty.scale(1)
    with distributed.Client(empty.scheduler_address) as client:
        client.wait_for_workers(1, timeout=60)
    original = distributed.wait

    def wait_then_lose_the_worker(*args, **kwargs):
        done = original(*args, **kwargs)
        empty.scale(0)
        deadline = time.time() + 30
        while empty.workers and time.time() < deadline:
            time.sleep(0.05)
        return done
    monkeypatch.setattr(distributed, "wait", wait_then_lose_the_worker)
    runner, result = _sweep_in_a_thread(scene, {RADIUS: (0.3, 0.9, 2)}, tmp_path / "frames",
                                        spp=SPP, resolution=SIZE,
                                        cluster=empty.scheduler_address, worker_timeout=2)
    runner.join(90)
    assert not runner.is_alive(), "the sweep waited on after its worker left"
    assert isinstance(result.get("error"), SweepError), result
    assert "the scheduler lost every worker, and none joined within 2 s" in str(result["error"])


@pytest.mark.slow
def test_a_frame_that_fails_on_a_worker_names_frame_worker_and_file(tmp_path, cluster):
    """A worker loads the scene itself (and keeps it; an edited file it
    loads again): its loader error comes back as one line naming the frame,
    the worker, the file and the problem."""
    scene = write_scene(tmp_path)
    settings = {RADIUS: (0.4, 0.8, 2)}
    mi_sdf.sweep(scene, settings, tmp_path / "first", spp=4, cluster=cluster.scheduler_address)
    plan = Sweep(scene, settings, str(tmp_path / "second"), spp=4)
    scene.write_text(scene.read_text().replace('<float name="fov" value="40"/>',
                                               '<float name="fov" value="40"/>'
                                               '<float name="fob" value="1"/>'))
    with pytest.raises(SweepError) as error:
        plan.run(cluster=cluster.scheduler_address, progress=False)
    message = str(error.value)
    assert len(message.splitlines()) == 1 and "[" not in message.split(": ", 1)[0]
    assert re.fullmatch(rf"frame [01] \(ball.root.radius=0.[48]\) on tcp://[\d.:]+: "
                        rf"{re.escape(str(scene))} \(line 6, col 4\): sensor 'camera': Found 1 "
                        rf"unreferenced property in sensor plugin of type \"perspective\": "
                        rf"float \"fob\": 1", message), message


@pytest.mark.parametrize("address, why", [
    ("head-node", r"missing port number in address 'head-node'"),
    ("http://127.0.0.1:8786", r"unknown address scheme 'http'"),
])
def test_a_malformed_scheduler_address_is_named_as_such(tmp_path, scene, address, why):
    with pytest.raises(SweepError) as error:
        mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 2)}, tmp_path / "frames", cluster=address)
    message = str(error.value)
    assert message.startswith(f"--cluster {address!r}: not a Dask scheduler address (")
    assert re.search(why, message) and message.endswith("; e.g. tcp://head-node:8786")
    assert not (tmp_path / "frames").exists()


def test_a_client_that_failed_to_start_is_not_left_for_the_garbage_collector(tmp_path, scene):
    """A malformed address makes Dask's Client fail half-way through its
    start; that half-made Client, left for a later garbage collection, would
    be closed from inside the next Client's start, a deadlock.
    The sweep collects it before it names the error."""
    gc.disable()  # (no collection of its own between the sweep and the check)
    try:
        with pytest.raises(SweepError):
            mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 2)}, tmp_path / "frames",
                         cluster="head-node")
        left = [o for o in gc.get_objects() if isinstance(o, distributed.Client)]
    finally:
        gc.enable()
    assert not left, left


@pytest.mark.slow
def test_a_sweep_that_loses_its_scheduler_says_so_and_keeps_its_frames(tmp_path, scene):
    out = tmp_path / "frames"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  **NO_DASHBOARD) as doomed:
        address = doomed.scheduler_address
        runner, result = _sweep_in_a_thread(scene, {RADIUS: (0.3, 0.9, 12)}, out, spp=SPP,
                                            resolution=SIZE, cluster=address)
        _wait_for_a_frame(out, runner)
    runner.join(90)  # (the cluster closed: its scheduler is gone)
    assert not runner.is_alive()
    error = result["error"]
    assert isinstance(error, RuntimeError) and len(str(error).splitlines()) == 1
    assert re.fullmatch(rf"--cluster {address}: lost the scheduler \(.*\); the \d+ frames "
                        rf"this run wrote are kept: run the sweep again to resume",
                        str(error)), error
    done = sorted(p.name for p in out.glob("*.exr"))
    assert tree(out) == sorted(done + [n.replace(".exr", ".png") for n in done]
                               + ["ball_sweep.json"])
