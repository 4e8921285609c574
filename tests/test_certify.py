"""``exo certify``: the bound against closed forms and SciPy, the sequential design's
guarantee by Monte Carlo, seeded draws, resume, reproduce commands, Dask, bad input."""

from __future__ import annotations

import json
import math
import shlex

import numpy as np
import pytest
from conftest import SMOKE, pipeline_copy, run_exo
from scipy.stats import beta, binom

from exo.core.errors import ExoError
from exo.core.progress import Silent
from exo.pipeline.load import load_config
from exo.report.certify import decide, draw_case, lower_bound, runs_needed, schedule
from stages import certify

# -- the bound --------------------------------------------------------------------------


@pytest.mark.parametrize("eps,delta,n", [(0.01, 1e-3, 688), (0.05, 0.05, 59), (0.1, 0.1, 22),
                                         (0.3, 0.1, 7), (0.001, 1e-6, 13809)])
def test_runs_needed_is_the_closed_form(eps, delta, n):
    # N = ⌈ln δ / ln(1 − ε)⌉ (688 for ε = 1 %, δ = 10⁻³: the number the issue states)
    assert runs_needed(eps, delta) == math.ceil(math.log(delta) / math.log(1 - eps)) == n


@pytest.mark.parametrize("n,k,delta", [(10, 1, 0.05), (688, 3, 1e-3), (50, 49, 0.1),
                                       (1000, 12, 1e-4), (7, 0, 0.1)])
def test_clopper_pearson_against_scipy_and_the_binomial_tail(n, k, delta):
    p = lower_bound(n, k, delta)
    # SciPy's beta quantile is the textbook form; agreement to 1e-12 is floating point only
    assert p == pytest.approx(beta.ppf(delta, n - k, k + 1), rel=1e-12, abs=1e-15)
    # its definition, independently: at p_L, n − k or more successes have probability δ
    assert binom.sf(n - k - 1, n, p) == pytest.approx(delta, rel=1e-7)


def test_runs_needed_with_failures_is_the_fewest():
    for k in (1, 2, 5, 20):
        n = runs_needed(0.01, 1e-3, k)
        assert lower_bound(n, k, 1e-3) >= 0.99 > lower_bound(n - 1, k, 1e-3)


def test_always_failing_never_certified_always_passing_certified_at_exactly_n():
    def runs(passed: bool, n: int):
        return [{"controllers": {"c": {"passed": passed}}} for _ in range(n)]

    fixed = schedule(0.01, 1e-3, 5000)
    assert fixed.looks == (688,)
    assert decide(fixed, runs(True, 688), ["c"])["c"]["certified"]
    assert not decide(fixed, runs(True, 687), ["c"])["c"]["certified"]
    for n in (688, 5000):
        v = decide(fixed, runs(False, n), ["c"])["c"]
        assert not v["certified"] and v["lower_bound"] == 0.0
    seq = schedule(0.01, 1e-3, 5000, sequential=True)
    v = decide(seq, runs(False, seq.looks[0]), ["c"])["c"]
    assert v["state"] == "not certifiable"  # decided at the first look


def _false_certifications(looks, certified, p: float, trials: int, rng) -> float:
    """Share of trials in which ``certified(n, k)`` at any of ``looks`` certifies a
    controller whose true pass probability is ``p`` (stopping at the first that does)."""
    fails = rng.random((trials, looks[-1])) > p
    cum = np.cumsum(fails, axis=1)
    hit = np.zeros(trials, bool)
    for n in looks:
        k = cum[:, n - 1]
        ok = np.array([certified(n, x) for x in range(int(k.max()) + 1)])
        hit |= ok[k]
    return float(hit.mean())


def test_sequential_design_keeps_its_level_and_naive_stopping_does_not():
    # ε = 10 %, δ = 10 %, at most 400 runs; the truth p = 0.9 sits on the claim's boundary,
    # where false certification is likeliest.  20 000 trials: a share's standard error is
    # ≤ 0.21 %, so 0.1 + 0.006 is three of them above δ.
    rng = np.random.default_rng(7)
    seq = schedule(0.1, 0.1, 400, sequential=True)
    assert len(seq.looks) > 3 and seq.delta_per_look == pytest.approx(0.1 / len(seq.looks))
    assert _false_certifications(seq.looks, seq.certified, 0.9, 20_000, rng) <= 0.1 + 0.006
    # testing every look at δ itself (what optional stopping must not do) breaks the level
    naive = _false_certifications(seq.looks, lambda n, k: lower_bound(n, k, 0.1) >= 0.9,
                                  0.9, 20_000, rng)
    assert naive > 0.1 + 0.02


def test_bad_levels_and_caps():
    for eps, delta in ((0.0, 0.1), (1.0, 0.1), (0.1, 0.0), (0.1, 1.0), (-1, 0.5)):
        with pytest.raises(ExoError):
            runs_needed(eps, delta)
    with pytest.raises(ExoError, match=r"certify\.max_runs"):
        schedule(0.01, 1e-3, 100)


# -- the draws --------------------------------------------------------------------------


def test_draws_are_seeded_per_index_and_inside_the_distribution(smoke_cfg):
    a = [draw_case(smoke_cfg, i) for i in range(50)]
    assert a == [draw_case(smoke_cfg, i) for i in range(50)]
    other = load_config(SMOKE, ["certify.seed=1"])
    assert draw_case(other, 0) != a[0]
    ce = smoke_cfg.certify
    for c in a:
        assert ce.heights[0] <= c.body.height <= ce.heights[1]
        bmi = c.body.mass / c.body.height ** 2
        assert ce.bmi[0] - 1e-9 <= bmi <= ce.bmi[1] + 1e-9
        assert ce.cycle_times[0] <= c.cycle_time <= ce.cycle_times[1]
        assert 0 <= c.disturbance_phase <= 2 * math.pi and c.disturbance
    # the draws fill the ranges (not all the same, not stuck at an end)
    assert np.std([c.body.height for c in a]) > 0.1


# -- the stage --------------------------------------------------------------------------

NMPC_ONLY = ["certify.controllers=[\"nmpc\"]"]


def _strip(cert: dict) -> dict:
    """A certificate without what may differ between equal runs (time, executor)."""
    return {k: v for k, v in cert.items() if k not in ("wall_time_s", "executor", "workers",
                                                       "scheduler")}


def test_workers_interrupt_and_resume_give_one_certificate(root, tmp_path):
    cfg = load_config(SMOKE, NMPC_ONLY)
    f1, m1 = certify.run(cfg, workers=1, root=root)
    one = certify.read_certificate(f1)
    assert m1["runs"] == 7 and one["runs"] == 7 and one["design"]["looks"] == [7]

    class StopAfterThree(Silent):
        def advance(self, done, **figures):
            if done >= 3:
                raise KeyboardInterrupt

    other = root / "other"
    other.mkdir()
    (other / "kernels").symlink_to((root / "kernels").resolve())
    with pytest.raises(KeyboardInterrupt):
        certify.run(cfg, workers=2, root=other, progress=StopAfterThree())
    partial = next((other / "certify").glob("*.partial"))
    assert len(list((partial / "runs").glob("*.json"))) >= 3
    f2, _ = certify.run(cfg, workers=2, root=other)
    assert _strip(certify.read_certificate(f2)) == _strip(one)
    assert json.loads((f2 / "runs.json").read_text()) == json.loads((f1 / "runs.json").read_text())


def test_always_passing_and_always_failing_on_the_real_loop(root):
    loose = load_config(SMOKE, [*NMPC_ONLY, "certify.error_bounds=[100,100,100]"])
    c = certify.read_certificate(certify.run(loose, workers=1, root=root)[0])["controllers"]["nmpc"]
    assert c["certified"] and c["runs"] == 7 and c["failures"] == 0
    assert c["lower_bound"] == pytest.approx(0.1 ** (1 / 7))
    tight = load_config(SMOKE, [*NMPC_ONLY, "certify.error_bounds=[1e-6,1e-6,1e-6]"])
    folder, _ = certify.run(tight, until_certified=True, workers=1, root=root)
    cert = certify.read_certificate(folder)
    c = cert["controllers"]["nmpc"]
    # every run fails: decided ("not certifiable") at the first look, never certified
    assert not c["certified"] and c["state"] == "not certifiable"
    assert cert["runs"] == cert["design"]["looks"][0] == c["failures"]
    assert len(c["failure_list"]) == c["failures"]


def test_a_failures_command_reproduces_it(pipeline, tmp_path):
    root = pipeline_copy(pipeline, tmp_path / "copy")
    # a --set of the user's that sets exo simulate's own defaults must not leak into the case
    user = ["simulate.initial_offset_deg=[1,2,3]", "simulate.disturbance_scale=2"]
    cfg = load_config(SMOKE, ["certify.controllers=[\"hybrid\",\"pi\"]", *user])
    folder, _ = certify.run(cfg, model=pipeline["model"], workers=2,
                            config_args=["--config", str(SMOKE),
                                         *(a for u in user for a in ("--set", u))], root=root)
    cert = certify.read_certificate(folder)
    assert cert["model_hash"] and cert["config_hash"]
    runs = json.loads((folder / "runs.json").read_text())
    fails = cert["controllers"]["pi"]["failure_list"]  # PI alone misses the knee/hip bounds
    assert fails, "PI alone was expected to fail the smoke bounds"
    checks = [("pi", fails[0])]
    hy = cert["controllers"]["hybrid"]["failure_list"]
    checks.append(("hybrid", hy[0]) if hy else ("hybrid", {
        "index": 0, "command": certify.reproduce_command(
            ["--config", str(SMOKE), *(a for u in user for a in ("--set", u))],
            certify.Case(**runs[0]["case"]), "hybrid",
            str(pipeline["model"]))}))
    for name, f in checks:
        args = shlex.split(f["command"])
        assert args[:2] == ["exo", "simulate"]
        p = run_exo(*args[1:], root=root)
        assert p.returncode == 0, p.stderr
        sim = next(d for d in (root / "simulate").iterdir()
                   if d.is_dir() and not d.name.endswith(".partial")
                   and json.loads((d / "manifest.json").read_text()).get("controller") == name
                   and f"{runs[f['index']]['case']['body']['mass']!r}" in (d / "manifest.json")
                   .read_text())
        summary = json.loads((sim / "summary.json").read_text())
        want = runs[f["index"]]["controllers"][name]
        # the same case in the same loop: the same numbers to the last bit
        assert summary["outcome"] == want["outcome"]
        assert summary["relative_tracking_error"] == want["relative_tracking_error"]


def test_dask_local_cluster_gives_the_local_certificate(root):
    pytest.importorskip("dask.distributed")
    cfg = load_config(SMOKE, NMPC_ONLY)
    local = certify.read_certificate(certify.run(cfg, workers=2, root=root)[0])
    other = root / "dask"
    other.mkdir()
    (other / "kernels").symlink_to((root / "kernels").resolve())
    folder, _ = certify.run(cfg, workers=2, executor="dask", root=other)
    dask = certify.read_certificate(folder)
    assert dask["executor"] == "dask"
    assert _strip(dask) == _strip(local)


# -- bad input --------------------------------------------------------------------------


def _one_line(p, needle):
    assert p.returncode == 2, p.stdout + p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.parametrize("args,needle", [
    (["--epsilon", "0"], "certify.epsilon"),
    (["--epsilon", "1.5"], "certify.epsilon"),
    (["--confidence", "1"], "certify.confidence"),
    (["--set", "certify.heights=[2.0,1.5]"], "certify.heights: empty range"),
    (["--set", "certify.heights=[2.0,2.4]", "--set", "certify.bmi=[40,60]"],
     "outside the model's (20, 250] kg"),
    (["--set", "certify.trajectories=[99]"], "certify.trajectories: id 99"),
    (["--set", "certify.trajectories=[0]"], "certify.trajectories: id 0 is not a held-out"),
    (["--set", "certify.heights=[1.2,1.2]", "--set", "certify.bmi=[13.888888888889,13.888888888889]"],
     "outside the model's (20, 250] kg"),
    (["--set", "certify.trajectories=[]"], "certify.trajectories: empty list"),
    (["--epsilon", "0.0001", "--confidence", "0.999999"], "certify.max_runs"),
    (["--controller", "bogus"], "certify.controllers"),
    (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler: only meaningful with the dask"),
    (["--executor", "dask", "--scheduler", "tcp://127.0.0.1:1"],
     "--scheduler: cannot reach the Dask scheduler at tcp://127.0.0.1:1"),
])
def test_bad_input_is_one_line(root, args, needle):
    if "dask" in args:
        pytest.importorskip("dask.distributed")
    p = run_exo("certify", "--config", SMOKE, "--controller", "nmpc", *args, root=root)
    _one_line(p, needle)
    assert not (root / "certify").exists() or not any(
        d for d in (root / "certify").iterdir() if not d.name.startswith("."))


def test_report_shows_the_configs_certificate(pipeline, tmp_path):
    root = pipeline_copy(pipeline, tmp_path / "copy")  # the session's stays as others expect
    p = run_exo("certify", "--config", SMOKE, root=root)
    assert p.returncode == 0, p.stderr
    assert "certify:" in p.stdout and "nmpc" in p.stdout
    p = run_exo("report", "--config", SMOKE, root=root)
    assert p.returncode == 0, p.stderr
    reports = [d for d in (root / "report").iterdir() if not d.name.startswith(".")
               and "certify" in json.loads((d / "manifest.json").read_text())["upstream"]]
    assert len(reports) == 1  # a new report: its key holds the certificate's
    report = reports[0]
    md = (report / "report.md").read_text()
    cert = certify.read_certificate(next(d for d in (root / "certify").iterdir()
                                         if not d.name.startswith(".")))
    assert "## Certificate" in md
    for c in cert["controllers"].values():
        assert c["claim"] in md
    manifest = json.loads((report / "manifest.json").read_text())
    assert manifest["upstream"]["certify"] in {d.name for d in (root / "certify").iterdir()}
    # the store reaches the certificate and its report: gc keeps both
    p = run_exo("store", "gc", "--root", root, "--config", SMOKE, "--dry-run", root=root)
    assert p.returncode == 0 and "certify/" not in p.stdout and report.name not in p.stdout


def test_dask_executor_runs_several_calls_and_refuses_threaded_workers():
    """Two calls on the same arguments (a sequential certificate's looks) both run; a
    worker with two threads would run two tasks on one set of controllers: refused."""
    pytest.importorskip("dask.distributed")
    import operator

    from dask.distributed import LocalCluster

    from exo.core.parallel import Executor

    with Executor("dask", 2) as ex:
        for _ in range(3):
            got = dict(ex.imap(math.sqrt, [1.0, 4.0, 9.0], operator.truth, (1,)))
            assert got == {1.0: 1.0, 4.0: 2.0, 9.0: 3.0}
    with LocalCluster(n_workers=1, threads_per_worker=2, dashboard_address=None) as cluster:
        with pytest.raises(ExoError, match="--nthreads 1"):
            Executor("dask", scheduler=cluster.scheduler_address).connect()
