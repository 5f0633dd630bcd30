"""The evaluation sweeps: smoke presets end to end, resuming, and Ray against the pool."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import pathlib
import signal
import subprocess
import sys
import time

import pytest
from contracts import shm_names

from anytime_mcts import ConfigError
from anytime_mcts.app.cli import main
from anytime_mcts.app.experiment import ResultsFile, comparable, sweep, sweep_preset

pytestmark = pytest.mark.slow  # minutes: sweeps, pools and Ray clusters


def test_continuous_smoke_writes_csv_plots_and_summary(tmp_path):
    rows = sweep("continuous", "smoke", tmp_path, workers=2, show_progress=False)
    spec = sweep_preset("continuous", "smoke")
    assert len(rows) == len(spec.cells("continuous")) == 12
    with open(tmp_path / "continuous.csv") as f:
        on_disk = list(csv.DictReader(f))
    assert len(on_disk) == 12 and {r["planner"] for r in on_disk} == {"pw", "pw_hoot", "ssp"}
    assert all(int(r["steps"]) == 40 for r in on_disk)
    for name in ("continuous_returns.png", "continuous_tau.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = (tmp_path / "continuous_summary.md").read_text()
    assert summary.count("| Pendulum-v1 |") == 6


def test_an_interrupted_sweep_resumes_without_recomputing(tmp_path):
    full = sweep("continuous", "smoke", tmp_path, workers=2, show_progress=False)
    path = tmp_path / "continuous.csv"
    lines = path.read_text().splitlines(keepends=True)
    # Keep 5 finished cells and half of a sixth line, as a kill in mid-write would leave.
    path.write_text("".join(lines[:6]) + lines[6][: len(lines[6]) // 2])
    assert len(ResultsFile(path).done()) == 5
    rows = sweep("continuous", "smoke", tmp_path, workers=2, show_progress=False)
    again = path.read_text().splitlines(keepends=True)
    assert again[:6] == lines[:6]  # the finished cells were neither lost nor recomputed
    assert len(again) == 13 and len(rows) == 12
    assert comparable(rows) == comparable(full)  # the rest came out the same


def test_a_sweep_with_two_planners_keeps_its_count_and_a_folder_holds_one_count(tmp_path):
    one = sweep("continuous", "smoke", tmp_path / "one", workers=2, show_progress=False)
    two = sweep("continuous", "smoke", tmp_path / "two", workers=2, show_progress=False, planners=2)
    assert {r["planners"] for r in one} == {1} and {r["planners"] for r in two} == {2}

    def key(r: dict) -> tuple:
        return r["env"], r["planner"], r["budget"], r["seed"]

    returns = {key(r): r["return"] for r in one}
    assert any(r["return"] != returns[key(r)] for r in two)  # the second search decided
    summary = (tmp_path / "two/continuous_summary.md").read_text()
    assert "2 planners merged at each decision" in summary
    with pytest.raises(ConfigError, match=r"holds episodes of 2 planner\(s\); planners 1 needs"):
        sweep("continuous", "smoke", tmp_path / "two", workers=2, show_progress=False)
    # Each row says what code made it and when: the clone's commit and today's date.
    assert all(r["commit"] and len(r["date"]) == 10 and r["date"][4] == "-" for r in one)
    # A CSV written before the columns were added reads as one planner's, and gains them
    # (an unknown commit and date).
    path = tmp_path / "one/continuous.csv"
    with open(path) as f:
        old = [
            {k: v for k, v in r.items() if k not in ("planners", "commit", "date")}
            for r in csv.DictReader(f)
        ]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(old[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(old)
    again = sweep("continuous", "smoke", tmp_path / "one", workers=2, show_progress=False)
    assert comparable(again) == comparable(one)
    assert path.read_text().splitlines()[0].endswith(",planners,commit,date")
    kept = list(csv.DictReader(path.read_text().splitlines()))
    assert {(r["planners"], r["commit"], r["date"]) for r in kept} == {("1", "", "")}


def test_experiment_takes_planners_and_refuses_a_bad_count_in_one_line(capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        main(["experiment", "continuous", "--out", str(tmp_path), "--planners", "0"])
    assert exit_info.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "argument --planners: '0'; allowed: auto, or an integer from 1" in line


def test_atari_smoke_compares_with_the_paper(tmp_path):
    rows = sweep("atari", "smoke", tmp_path, workers=2, show_progress=False)
    assert len(rows) == 10
    summary = (tmp_path / "atari_summary.md").read_text()
    assert "| Freeway |" in summary and "| 3 | 0 |" in summary  # the paper's Table 1 row


def test_ray_gives_the_results_of_the_local_pool(tmp_path):
    import ray  # the ray extra, installed by scripts/test

    del ray
    local = sweep("continuous", "smoke", tmp_path / "local", workers=2, show_progress=False)
    remote = sweep("continuous", "smoke", tmp_path / "ray", executor="ray", show_progress=False)
    assert comparable(local) == comparable(remote)


def test_robustness_smoke_covers_both_clocks_every_planner_and_resumes(tmp_path):
    from anytime_mcts.app.experiment import ROBUST_PLANNERS, ROBUST_PLANTS, robustness_table

    rows = sweep("robustness", "smoke", tmp_path, workers=2, show_progress=False)
    planners = {p.label for p in ROBUST_PLANNERS}
    sim = [r for r in rows if r["clock"] == "sim"]
    real = [r for r in rows if r["clock"] == "real"]
    assert {r["env"] for r in sim} == {p.label for p in ROBUST_PLANTS}
    assert {r["planner"] for r in sim} == planners
    # The smoke's real clock runs the exact plant only: no noise to model, no oracle.
    assert {r["planner"] for r in real} == planners - {"ssp noise model", "oracle"}
    mismatched = {p.label for p in ROBUST_PLANTS if "params" in p.options}
    assert {r["env"] for r in sim if r["planner"] == "oracle"} == mismatched
    assert {r["env"] for r in sim if r["planner"] == "ssp adapt"} == {
        p.label for p in ROBUST_PLANTS if not p.env.startswith("ALE/")
    }
    noisy = {
        p.label
        for p in ROBUST_PLANTS
        if p.options.get("actuator_noise") or p.env.startswith("ALE/")  # sticky by default
    }
    assert {r["env"] for r in sim if r["planner"] == "ssp noise model"} == noisy
    assert all(r["steps"] == 12 for r in rows)
    # Fixed holds are what they say; ps decides every step.
    by = {(r["clock"], r["env"], r["planner"]): r for r in rows}
    assert json.loads(by[("sim", "Pendulum-v1", "ssp tau=3")]["tau_hist"]) == {"3": 4}
    assert by[("sim", "Pendulum-v1", "ps")]["decisions"] == 12
    table = robustness_table(rows)
    assert sum("ok" in t for t in table) == len(ROBUST_PLANTS) + 1  # ssp, per plant and clock
    # Paired on the seeds: every row but ssp has its difference to ssp, adapt to the oracle.
    assert all(("diff" in t) == (t["planner"] != "ssp") for t in table)
    assert {t["plant"] for t in table if "adapt_ok" in t} == mismatched
    t = next(
        t for t in table if (t["clock"], t["plant"], t["planner"]) == ("sim", "Pendulum-v1", "ps")
    )
    ssp_row = by[("sim", "Pendulum-v1", "ssp")]
    assert t["diff"] == pytest.approx(
        by[("sim", "Pendulum-v1", "ps")]["return"] - ssp_row["return"]
    )
    assert (tmp_path / "robustness_returns.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| real | Pendulum-v1 | ps |" in (tmp_path / "robustness_summary.md").read_text()
    again = sweep("robustness", "smoke", tmp_path, workers=2, show_progress=False)
    assert comparable(again) == comparable(rows)  # resumed: nothing recomputed or lost
    # The benchmark prints the same table (here from the finished CSV).
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["bench", "robustness", "--out", str(tmp_path), "--json"]) == 0
    assert json.loads(out.getvalue())["rows"] == json.loads(json.dumps(table))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_signal_stops_a_sweep_keeps_its_rows_and_leaves_nothing_running(tmp_path, sig):
    import psutil

    before = shm_names()
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "anytime_mcts.app.cli", "experiment", "robustness", "--preset",
         "smoke", "--out", str(out), "--workers", "2", "--quiet", "--clock", "sim"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    csv_path = out / "robustness.csv"
    end = time.monotonic() + 120
    while time.monotonic() < end:
        if csv_path.exists() and len(csv_path.read_text().splitlines()) >= 3:
            break
        time.sleep(0.05)
    children = psutil.Process(proc.pid).children(recursive=True)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 128 + sig, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"anytime-mcts: stopped by {signal.Signals(sig).name}; "
    ), err
    kept = len(ResultsFile(csv_path).done())
    assert kept >= 2 and f"{kept} finished cells kept in {csv_path}" in lines[0]
    _, alive = psutil.wait_procs(children, timeout=5.0)
    assert not [p for p in alive if p.status() != psutil.STATUS_ZOMBIE]
    assert shm_names() <= before
    if sig != signal.SIGTERM:  # the same rows as after SIGTERM: resumed once, below
        return
    # Resuming finishes the sweep without recomputing what was kept.
    rows = sweep("robustness", "smoke", out, workers=2, show_progress=False, clocks=("sim",))
    assert len(ResultsFile(csv_path).done()) == len(rows) > kept


# -- a real Ray cluster whose nodes do not have the project ----------------------------------


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def _ray_head_in_a_venv(version: str):
    """A Ray head started from a virtualenv of its own with only ``ray==version``
    installed, from the package index this project installs from; stopped, and its files
    removed, whatever happens. Skips the test when that virtualenv cannot be made."""
    import shutil
    import tempfile

    import psutil

    home = pathlib.Path(tempfile.mkdtemp(prefix="anytime-mcts-bare-ray-"))
    temp_dir = home / "t"  # Ray's sockets live here: the path stays short
    venv = home / "venv"
    made = subprocess.run([sys.executable, "-m", "venv", str(venv)], capture_output=True)
    pip = subprocess.run(
        [str(venv / "bin/python"), "-m", "pip", "install", "-q", f"ray=={version}"],
        capture_output=True,
        text=True,
    )
    if made.returncode or pip.returncode:
        shutil.rmtree(home, ignore_errors=True)
        pytest.skip(f"no virtualenv with ray=={version} here: {pip.stderr[-300:]}")
    port = _free_port()
    head = subprocess.Popen(
        [str(venv / "bin/ray"), "start", "--head", "--block", f"--port={port}",
         f"--temp-dir={temp_dir}", "--include-dashboard=false", "--disable-usage-stats",
         "--num-cpus=2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip

    def mine() -> list[psutil.Process]:
        found = []
        for p in psutil.process_iter(["cmdline"]):
            with contextlib.suppress(psutil.Error):
                if any(str(home) in part for part in p.info["cmdline"] or []):
                    found.append(p)
        return found

    try:
        end = time.monotonic() + 120
        while not any("raylet" in " ".join(p.cmdline()) for p in mine()):
            assert head.poll() is None and time.monotonic() < end, "the Ray head did not start"
            time.sleep(0.5)
        yield f"127.0.0.1:{port}", venv
    finally:
        head.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            head.wait(timeout=30)
        left = mine()
        for p in left:
            with contextlib.suppress(psutil.Error):
                p.kill()
        psutil.wait_procs(left, timeout=10)
        shutil.rmtree(home, ignore_errors=True)


@pytest.fixture(scope="module")
def bare_ray_head():
    """A head with only the driver's Ray installed."""
    import ray

    with _ray_head_in_a_venv(ray.__version__) as head:
        yield head


def test_a_cluster_on_another_ray_version_is_one_line(tmp_path, capsys):
    import ray

    major, minor, *_ = ray.__version__.split(".")
    other = f"{major}.{int(minor) - 1}.0"
    with _ray_head_in_a_venv(other) as (address, _):
        argv = ["experiment", "continuous", "--preset", "smoke", "--executor", "ray",
                "--ray-address", address, "--quiet", "--out", str(tmp_path)]  # fmt: skip
        assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"anytime-mcts: error: the Ray cluster at {address} runs another Ray")
    assert other in err and ray.__version__ in err and err.endswith("the driver's versions")
    assert not (tmp_path / "continuous.csv").exists() or len(ResultsFile(
        tmp_path / "continuous.csv").done()) == 0  # fmt: skip


def test_a_cluster_without_the_project_gets_it_shipped_and_gives_the_pools_rows(
    tmp_path, bare_ray_head
):
    address, venv = bare_ray_head
    probe = subprocess.run(
        [str(venv / "bin/python"), "-c", "import numba"], capture_output=True, text=True
    )
    assert "No module named 'numba'" in probe.stderr  # the nodes have only Ray
    local = sweep("continuous", "smoke", tmp_path / "local", workers=2, show_progress=False)
    remote = sweep(
        "continuous", "smoke", tmp_path / "ray", executor="ray", ray_address=address,
        show_progress=False,
    )  # fmt: skip
    assert comparable(remote) == comparable(local)
    # Resume across executors: half the rows kept, the rest from the other executor.
    for first, then in (("ray", "local"), ("local", "ray")):
        path = tmp_path / first / "continuous.csv"
        lines = path.read_text().splitlines(keepends=True)
        path.write_text("".join(lines[:7]))
        kw = {"executor": "ray", "ray_address": address} if then == "ray" else {"workers": 2}
        rows = sweep("continuous", "smoke", tmp_path / first, show_progress=False, **kw)
        assert path.read_text().splitlines(keepends=True)[:7] == lines[:7]
        assert comparable(rows) == comparable(local)


def test_a_cluster_without_the_project_and_nothing_shipped_is_one_line(
    tmp_path, bare_ray_head, capsys
):
    address, _ = bare_ray_head
    argv = ["experiment", "continuous", "--preset", "smoke", "--executor", "ray",
            "--ray-address", address, "--ray-runtime-env", "none", "--quiet",
            "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"anytime-mcts: error: a node of the Ray cluster at {address} lacks a")
    assert "No module named" in err and "--ray-runtime-env none" in err
    argv[argv.index("none")] = "[1]"
    assert main(argv) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "anytime-mcts: error: --ray-runtime-env is '[1]'; allowed: none or a JSON object"
    )


def test_an_address_where_no_cluster_answers_is_one_line_at_once(tmp_path, capsys):
    port = _free_port()
    t0 = time.monotonic()
    argv = ["experiment", "continuous", "--preset", "smoke", "--executor", "ray",
            "--ray-address", f"127.0.0.1:{port}", "--quiet", "--out", str(tmp_path)]  # fmt: skip
    code = main(argv)
    assert code == 2 and time.monotonic() - t0 < 10
    assert capsys.readouterr().err.strip() == (
        f"anytime-mcts: error: no Ray cluster answers at 127.0.0.1:{port} (Connection refused); "
        f"start its head with: ray start --head --port={port}"
    )
