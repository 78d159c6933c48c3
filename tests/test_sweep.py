"""`orchestrator sweep` on Dask distributed: a real scheduler and workers on 127.0.0.1, faults, resuming."""

import csv
import signal
import socket
import re
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from orchestrator.config.sweep import assign, expand, load_sweep

ROOT = Path(__file__).resolve().parent.parent
DASK = str(Path(sys.executable).parent / "dask")

SMALL = """
[sweep]
name = "small"
base = "mimo_paper"
cycles = {cycles}

[[grid]]
field = "economics.products.A.price"
values = {prices}

[[grid]]
field = "control.threshold"
values = [0.3, 0.5]
"""


def _sweep_file(tmp_path, name="small.toml", cycles=1, prices="[15.0, 17.0, 19.0, 21.0]", **edits):
    path = tmp_path / name
    text = SMALL.format(cycles=cycles, prices=prices)
    for old, new in edits.items():
        text = text.replace(old, new)
    path.write_text(text)
    return path


def _cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def _rows(folder):
    with (folder / "rows.csv").open(newline="") as handle:
        return list(csv.DictReader(handle))


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster():
    """A Dask scheduler and two single-thread workers started through Dask's own command line."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    common = ["--no-dashboard"]
    scheduler = subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), *common],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = [subprocess.Popen([DASK, "worker", address, "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1",
                                 *common], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(2)]
    from distributed import Client

    with Client(address, timeout="30s") as client:
        client.wait_for_workers(2, timeout=60)
    yield address, workers
    for process in workers + [scheduler]:
        if process.poll() is None:
            process.terminate()
    for process in workers + [scheduler]:
        try:
            process.wait(timeout=5)  # a worker that lost its scheduler may linger: it is killed then
        except subprocess.TimeoutExpired:
            process.kill()


def test_sweep_on_a_scheduler_and_two_workers(tmp_path, cluster):
    address, _ = cluster
    out = tmp_path / "out"
    result = _cli("sweep", _sweep_file(tmp_path), "--scheduler", address, "--out", out)
    assert result.returncode == 0, result.stderr
    rows = _rows(out)
    assert len(rows) == 8 and all(r["status"] == "ok" for r in rows)
    assert len({r["worker"] for r in rows}) == 2  # both workers ran cases
    table = pq.read_table(out / "results.parquet").to_pylist()
    assert sorted(r["index"] for r in table) == list(range(8))
    by_price = {(r["economics.products.A.price"], r["control.threshold"]): r for r in table}
    # a dearer A earns more, delivered in full (the realized figures of each run)
    assert by_price[(21.0, 0.3)]["realized_profit"] > by_price[(15.0, 0.3)]["realized_profit"]
    assert all(r["worst_delivery"] >= 0.995 and r["reschedules"] == 0 for r in table)
    assert (out / "summary.png").stat().st_size > 5000 and "| fast | 8 | 0 |" in (out / "summary.md").read_text()


def test_a_worker_killed_mid_sweep_loses_no_case(tmp_path, cluster):
    address, workers = cluster
    out = tmp_path / "out"
    sweep = subprocess.Popen([sys.executable, "-m", "orchestrator", "sweep", str(_sweep_file(tmp_path, cycles=15)),
                              "--scheduler", address, "--out", str(out)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not ((out / "rows.csv").is_file() and len(_rows(out)) >= 1):
        time.sleep(0.2)
    assert len(_rows(out)) < 8, "the sweep ended before a worker could be killed"
    workers[0].send_signal(signal.SIGKILL)
    stdout, stderr = sweep.communicate(timeout=600)
    assert sweep.returncode == 0, stderr
    rows = _rows(out)
    assert len(rows) == 8 and all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]


def test_resume_skips_finished_cases(tmp_path):
    out = tmp_path / "out"
    first = _cli("sweep", _sweep_file(tmp_path, prices="[15.0, 17.0]"), "--out", out, "--workers", "1")
    assert first.returncode == 0 and "4 ran, 0 already done" in first.stdout, first.stderr
    extended = _sweep_file(tmp_path, prices="[15.0, 17.0, 19.0]")
    refused = _cli("sweep", extended, "--out", out)
    assert refused.returncode == 2 and "another definition" in refused.stderr and "--resume" in refused.stderr
    resumed = _cli("sweep", extended, "--out", out, "--resume", "--workers", "1")
    assert resumed.returncode == 0 and "2 ran, 4 already done" in resumed.stdout, resumed.stderr
    again = _cli("sweep", extended, "--out", out)
    assert again.returncode == 0 and "0 ran, 6 already done" in again.stdout
    assert len(pq.read_table(out / "results.parquet")) == 6


@pytest.mark.parametrize("edits, message", [
    ({'"control.threshold"': '"control.threshhold"'}, "did you mean 'threshold'"),
    ({"values = [0.3, 0.5]": "values = []"}, "grid[1].values: expected a non-empty array"),
    ({'"economics.products.A.price"': '"disturbances[2].size"'}, "the scenario has 0 entries in 'disturbances'"),
    ({'"economics.products.A.price"': '"economics..price"'}, "expected dotted names"),
])
@pytest.mark.hostile
def test_bad_sweep_input_is_one_line(tmp_path, edits, message):
    result = _cli("sweep", _sweep_file(tmp_path, **edits), "--out", tmp_path / "out")
    assert result.returncode == 2 and message in result.stderr, result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1


@pytest.mark.hostile
def test_an_unreachable_scheduler_is_one_line_within_ten_seconds(tmp_path):
    started = time.monotonic()
    result = _cli("sweep", _sweep_file(tmp_path), "--scheduler", f"tcp://127.0.0.1:{_free_port()}",
                  "--out", tmp_path / "out", timeout=120)
    assert result.returncode == 2 and "no Dask scheduler answered within 10 s" in result.stderr
    assert "Traceback" not in result.stderr and time.monotonic() - started < 40


@pytest.mark.hostile
def test_a_folder_of_other_results_is_refused(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "notes.txt").write_text("mine")
    result = _cli("sweep", _sweep_file(tmp_path), "--out", tmp_path / "out")
    assert result.returncode == 2 and "is not empty and holds no sweep" in result.stderr


def test_cases_and_their_seeds_are_deterministic(tmp_path):
    path = _sweep_file(tmp_path, **{"cycles = 1": "cycles = 1\nsamples = 3\ncontrollers = [\"fast\", \"explicit\"]\n"
                                                  "seed = 7\n\n[[random]]\nfield = \"economics.products.B.price\"\n"
                                                  "low = 20.0\nhigh = 30.0"})
    spec = load_sweep(path)
    cases, again = expand(spec), expand(spec)
    assert len(cases) == 4 * 2 * 3 * 2
    assert [(c.seed, c.assignments) for c in cases] == [(c.seed, c.assignments) for c in again]
    draws = [c.assignments["economics.products.B.price"] for c in cases]
    assert all(20.0 <= d < 30.0 for d in draws) and len(set(draws)) == 4 * 2 * 3
    fast = [c for c in cases if c.controller == "fast"]
    explicit = [c for c in cases if c.controller == "explicit"]
    assert [c.seed for c in fast] == [c.seed for c in explicit]  # both controllers see the same draws
    assert len({c.key for c in cases}) == len(cases)


def test_assign_sets_nested_and_listed_fields():
    data = {"control": {"threshold": 0.1}, "disturbances": [{"size": 1.0}]}
    assign(data, "control.threshold", 0.2)
    assign(data, "disturbances[0].size", -0.5)
    assign(data, "economics.products.A.price", 3.0)
    assert data == {"control": {"threshold": 0.2}, "disturbances": [{"size": -0.5}],
                    "economics": {"products": {"A": {"price": 3.0}}}}


@pytest.mark.parametrize("path", sorted((ROOT / "sweeps").glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_sweeps_expand_to_valid_scenarios(path):
    from orchestrator.config.scenario import scenario_source
    from orchestrator.config.sweep import case_scenario

    spec = load_sweep(path)
    data, base = scenario_source(spec.base_path())
    for case in expand(spec)[:: max(1, len(expand(spec)) // 4)]:
        scenario = case_scenario(data, base, case)
        for name, value in case.assignments.items():  # every assigned value is the scenario's, read back typed
            assert _scenario_field(scenario, name) == pytest.approx(value), (path.stem, name)


def _scenario_field(scenario, name: str):
    """The scenario's value of a sweep field path (economics.products.P.x is scenario.products[P].x)."""
    parts = re.findall(r"[^.\[\]]+|\[\d+\]", name)
    if parts[:2] == ["economics", "products"]:
        value, parts = scenario.products[parts[2]], parts[3:]
    else:
        value = scenario
    for part in parts:
        value = value[int(part[1:-1])] if part.startswith("[") else getattr(value, part)
    return value


def test_ctrl_c_keeps_every_finished_row(tmp_path):
    out = tmp_path / "out"
    sweep = subprocess.Popen([sys.executable, "-m", "orchestrator", "sweep", str(_sweep_file(tmp_path, cycles=15)),
                              "--workers", "1", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not ((out / "rows.csv").is_file() and len(_rows(out)) >= 1):
        time.sleep(0.2)
    sweep.send_signal(signal.SIGINT)
    stdout, stderr = sweep.communicate(timeout=120)
    assert sweep.returncode == 130, stderr
    finished = _rows(out)
    assert 1 <= len(finished) < 8 and "interrupted (every finished row kept)" in stdout
    assert len(pq.read_table(out / "results.parquet")) == len(finished)


def test_paired_axes_run_on_the_same_draws(tmp_path):
    """[[paired]]: every value of a paired axis meets the draws of the others, as the controllers do; the
    definition (what resuming matches on) changes with it, and a sweep without one keeps its definition."""
    path = _sweep_file(tmp_path, **{"cycles = 1": "cycles = 1\nsamples = 2\n\n[[random]]\nfield = "
                                                  "\"disturbances[0].size\"\nlow = -0.1\nhigh = 0.1\n\n[[paired]]\n"
                                                  "field = \"scheduling.replan\"\n"
                                                  "values = [\"threshold\", \"delivery\"]"})
    spec = load_sweep(path)
    cases = expand(spec)
    assert len(cases) == 4 * 2 * 2 * 2 and len({c.key for c in cases}) == len(cases)
    by_policy = {p: [(c.seed, c.assignments["disturbances[0].size"]) for c in cases
                     if c.assignments["scheduling.replan"] == p] for p in ("threshold", "delivery")}
    assert by_policy["threshold"] == by_policy["delivery"]
    assert "scheduling.replan" in spec.fields
    import dataclasses

    assert dataclasses.replace(spec, paired=()).definition() != spec.definition()
    plain = load_sweep(_sweep_file(tmp_path, name="plain.toml"))
    assert [c.key for c in expand(plain)] == [c.key for c in expand(dataclasses.replace(plain, paired=()))]


def test_the_policy_table_counts_delivery_profit_and_replans():
    from studies.policy_study import policy_table

    rows = [{"scheduling.replan": policy, "family": family, "worst_delivery": delivered, "realized_profit": profit,
             "reschedules": replans, "replan_s": 0.5 * replans}
            for policy, family, delivered, profit, replans in (
                ("threshold", "siso", 0.93, 100.0, 0), ("threshold", "mimo", 1.0, 50.0, 1),
                ("delivery", "siso", 1.0, 90.0, 1), ("delivery", "mimo", 0.996, 40.0, 2))]
    table = {(t["policy"], t["family"]): t for t in policy_table(rows)}
    assert table["threshold", "all"]["delivered_share"] == 0.5 and table["delivery", "all"]["delivered_share"] == 1.0
    assert table["delivery", "all"]["realized_profit"] == 65.0 and table["delivery", "all"]["replans"] == 1.5
    assert table["threshold", "siso"]["worst_delivery"] == 0.93 and ("both", "all") not in table


def test_the_policy_study_has_families_read_through_the_instruments():
    """The instrumented families draw an unmeasured feed step and a C_b pulse on mimo_analyzer: every case keeps the
    analyzer and carries its draw within the family's ranges."""
    from orchestrator.config.scenario import scenario_source
    from orchestrator.config.sweep import case_scenario, expand
    from studies.policy_study import policy_sweeps

    specs = {spec.name: spec for spec in policy_sweeps({"analyzer_feed": 3, "analyzer_pulse": 3})}
    assert sorted(specs) == ["policy_analyzer_feed", "policy_analyzer_pulse"]
    for name, (source, low, high) in {"policy_analyzer_feed": ("C_a0", -0.3, -0.05),
                                      "policy_analyzer_pulse": ("d_C_b", -0.3, 0.3)}.items():
        data, path = scenario_source(specs[name].base_path())
        cases = [case_scenario(data, path, case) for case in expand(specs[name])]
        assert len(cases) == 3 * 4  # three draws, each under the four policies
        for scenario in cases:
            assert [i.name for i in scenario.measurements.instruments] == ["T_l", "C_b"]
            (disturbance,) = scenario.disturbances
            assert disturbance.input == source and low <= disturbance.size <= high
