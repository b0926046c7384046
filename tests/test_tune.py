"""`hiercon tune`: the objective by hand, the exact pruner, a tiny resumable study (ideal driver), Dask, CLI."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.sweep import read_rows, sweep_from_mapping, sweep_results
from hiercon_mj.experiments.tune import TuneSettings, score, tune_settings

optuna = pytest.importorskip("optuna")

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def _row(margin: float | None, spec: bool = True, status: str = "ok") -> dict:
    return {"status": status, "spec_satisfied": spec, "contracts.P1.margin": margin}


def test_objective_by_hand() -> None:
    s = TuneSettings(infeasible_penalty=0.5)
    a = score([_row(0.004), _row(0.002)], s)
    assert a.feasible and a.value == 0.002 and a.worst == 0.002
    b = score([_row(0.004), _row(0.003, spec=False)], s)
    assert not b.feasible and b.unsatisfied == 1 and b.value == pytest.approx(0.003 - 0.5)
    c = score([_row(0.004), _row(None, status="error")], s)  # a failed run counts as −penalty
    assert not c.feasible and c.failed == 1 and c.worst == -0.5 and c.value == pytest.approx(-1.0)
    d = score([_row(0.004, spec=False)], dataclasses.replace(s, require_spec=False))
    assert d.feasible and d.value == 0.004
    two = TuneSettings(margins=("contracts.P1.margin", "contracts.P2.margin"))
    e = score([{**_row(0.004), "contracts.P2.margin": 0.001}], two)
    assert e.value == 0.001 and e.per_margin == {"contracts.P1.margin": 0.004, "contracts.P2.margin": 0.001}
    with pytest.raises(ValueError, match="without runs"):
        score([], s)


def test_objective_only_falls_as_seeds_are_added() -> None:
    # what makes the hopeless pruner exact
    rng = np.random.default_rng(1)
    s = TuneSettings()
    for _ in range(200):
        rows = [_row(float(rng.normal(0, 0.01)) if rng.random() > 0.1 else None, spec=bool(rng.random() > 0.2),
                     status="ok" if rng.random() > 0.1 else "error") for _ in range(5)]
        vals = [score(rows[:k], s).value for k in range(1, 6)]
        assert all(b <= a for a, b in itertools.pairwise(vals)), vals


def test_hopeless_pruner() -> None:
    from hiercon_mj.experiments.tune.study import HopelessPruner

    study = optuna.create_study(direction="maximize", pruner=HopelessPruner())
    dist = {"x": optuna.distributions.FloatDistribution(0.0, 1.0)}
    for v in (0.002, 0.005):
        study.add_trial(optuna.trial.create_trial(params={"x": 0.5}, distributions=dist, value=v))
    low = study.ask(dist)
    low.report(0.004, step=0)
    assert low.should_prune()  # 4 mm so far can only fall: never above the best 5 mm
    high = study.ask(dist)
    high.report(0.006, step=0)
    assert not high.should_prune()
    fresh = optuna.create_study(direction="maximize", pruner=HopelessPruner())
    t = fresh.ask(dist)
    t.report(-1.0, step=0)
    assert not t.should_prune()  # nothing finished yet


@pytest.mark.parametrize("bad, match", [
    ({"colour": 1}, "unknown key 'colour'"),
    ({"sampler": "bayes"}, "sampler"),
    ({"runs": 0}, "runs"),
    ({"margins": []}, "margins"),
    ({"infeasible_penalty": -1.0}, "infeasible_penalty"),
    ({"trials": 0}, "trials"),
])
def test_bad_tune_sections_name_the_problem(bad: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        tune_settings(bad, source="f.toml")


def test_shipped_tuning_problem_matches_its_random_sweep() -> None:
    from hiercon_mj.experiments.sweep import load_sweep, plan_tasks

    d = load_sweep(EXPERIMENTS / "tune_thesis_gains.toml")
    s = tune_settings(d.tune)
    assert s.sampler == "tpe" and s.runs == d.samples * len(d.seeds) and len(d.seeds) >= 3
    assert set(s.fresh(d.seeds)).isdisjoint(d.seeds)
    assert d.fixed["sim.preset"] in ("lab", "worn")
    assert len(plan_tasks(d, "/nonexistent-not-written")) == s.runs  # every point of the sweep validates


def test_an_invalid_suggested_point_fails_and_is_not_queued_again(tmp_path: Path) -> None:
    from hiercon_mj.experiments.tune.study import run_tune

    d = tiny(parameters=[{"key": "tracking.goto_k_v", "low": -2.0, "high": -1.0}])  # gains must be positive
    with pytest.raises(ConfigError, match="goto_k_v"):
        run_tune(d, tmp_path, workers=0, progress=False)
    study = optuna.load_study(study_name=d.name, storage=f"sqlite:///{tmp_path / 'study.db'}")
    assert [t.state.name for t in study.trials] == ["FAIL"]


def tiny(**extra) -> object:
    data = {
        "name": "tiny-tune", "base": "lab_case1.toml", "driver": "ideal", "seeds": [0, 1],
        "fixed": {"run.duration": 30.0},
        "parameters": [{"key": "tracking.goto_k_v", "low": 1.0, "high": 4.0, "scale": "log"},
                       {"key": "tracking.goto_k_omega", "low": 2.0, "high": 10.0}],
        "objective": "contracts.P1.margin", "maximize": True,
        "tune": {"trials": 3, "startup_trials": 2, "sampler_seed": 3},
    }
    data.update(extra)
    return sweep_from_mapping(data, base_dir=EXPERIMENTS)


def _worst_by_hand(rows: list[dict], params: dict, seeds: list[int]) -> tuple[float, bool]:
    mine = [r for r in rows if r["seed"] in seeds
            and all(r[f"param.{k}"] == pytest.approx(v, rel=1e-9) for k, v in params.items())]
    assert len(mine) == len(seeds)
    return min(r["contracts.P1.margin"] for r in mine), all(r["spec_satisfied"] for r in mine)


def test_tiny_study_prunes_exactly_reruns_and_resumes(tmp_path: Path) -> None:
    from hiercon_mj.experiments.tune.study import run_tune

    d = tiny()
    # queue a good point, then a worse one (slow and sluggish): the second must be pruned after one seed
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 'study.db'}", study_name=d.name,
                                direction="maximize")
    study.enqueue_trial({"tracking.goto_k_v": 3.0, "tracking.goto_k_omega": 6.0})
    study.enqueue_trial({"tracking.goto_k_v": 1.0, "tracking.goto_k_omega": 2.0})
    res = run_tune(d, tmp_path, workers=0, progress=False)
    assert (tmp_path / "study.db").is_file() and not res.interrupted
    assert len(res.trials) == 3 and {t["state"] for t in res.trials} <= {"COMPLETE", "PRUNED"}
    rows = read_rows(tmp_path)
    complete = [t for t in res.trials if t["state"] == "COMPLETE"]
    for t in complete:
        worst, spec = _worst_by_hand(rows, t["params"], [0, 1])
        assert t["runs"] == 2 and t["worst"] == pytest.approx(worst) and t["feasible"] == spec
        assert t["value"] == pytest.approx(worst if spec else worst - 1.0)
    first_seed = {}
    for t in res.trials[:2]:
        mine = [r for r in rows if r["seed"] == 0 and r["param.tracking.goto_k_v"] == t["params"]["tracking.goto_k_v"]]
        first_seed[t["number"]] = mine[0]["contracts.P1.margin"]
    assert res.trials[0]["state"] == "COMPLETE" and first_seed[1] < res.trials[0]["value"]
    assert res.trials[1]["state"] == "PRUNED" and res.trials[1]["runs"] == 1
    for t in res.trials:  # pruned only when already below the best trial finished before it
        if t["state"] == "PRUNED":
            earlier = [c["value"] for c in complete if c["number"] < t["number"]]
            assert t["runs"] == 1 and earlier and t["value"] < max(earlier)
    assert res.best["value"] == max(t["value"] for t in complete)
    worst, spec = _worst_by_hand(rows, res.best["params"], [1000, 1001])  # the re-run on fresh seeds
    assert res.fresh["seeds"] == [1000, 1001] and res.fresh["worst"] == pytest.approx(worst)
    assert (tmp_path / "figures" / "history.png").stat().st_size > 1000
    df = sweep_results(tmp_path)
    assert len(df) == len(rows) and df.attrs["units"]["contracts.P1.margin"] == "m"

    again = run_tune(d, tmp_path, settings=dataclasses.replace(res.settings, trials=4), workers=0, progress=False)
    assert [t["number"] for t in again.trials[:3]] == [t["number"] for t in res.trials]
    assert [t["value"] for t in again.trials[:3]] == [t["value"] for t in res.trials]
    assert len(again.trials) == 4 and again.ran <= 2  # one new trial; the fresh re-run was stored
    with pytest.raises(ConfigError, match="different"):
        run_tune(tiny(seeds=[0]), tmp_path, workers=0, progress=False)


def test_dask_and_pool_give_the_same_trials(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    from hiercon_mj.experiments.tune.study import run_tune

    # two trials at once on each; the random sampler asks in the same order, the ideal runs are deterministic
    d = tiny(seeds=[0], tune={"trials": 2, "sampler": "random", "pruner": "none"})
    pool = run_tune(d, tmp_path / "pool", workers=2, progress=False, rerun_best=False, figures=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        dask = run_tune(d, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False,
                        rerun_best=False, figures=False)
    got = sorted((t["params"]["tracking.goto_k_v"], t["value"]) for t in dask.trials)
    want = sorted((t["params"]["tracking.goto_k_v"], t["value"]) for t in pool.trials)
    assert got == want and len(got) == 2 and not math.isnan(got[0][1]) and got[0][0] != got[1][0]


def test_cli_tune_against_a_sweep(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hiercon_mj.cli import main

    f = tmp_path / "t.toml"
    f.write_text(
        f'name = "cli-tune"\nbase = "{(EXPERIMENTS / "lab_case1.toml").as_posix()}"\ndriver = "ideal"\n'
        'mode = "random"\nsamples = 2\nseeds = [0]\nobjective = "contracts.P1.margin"\nmaximize = true\n'
        '[fixed]\n"run.duration" = 30.0\n'
        '[[parameters]]\nkey = "tracking.goto_k_v"\nlow = 1.0\nhigh = 4.0\nscale = "log"\n'
        '[tune]\ntrials = 5\nruns = 2\n', encoding="utf-8")  # the run budget ends the study at 2 trials
    assert main(["sweep", str(f), "--out", str(tmp_path / "s"), "--workers", "0", "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["tune", str(f), "--out", str(tmp_path / "t"), "--workers", "0", "--no-progress",
                 "--against", str(tmp_path / "s")]) == 0
    out = capsys.readouterr().out
    assert out.lstrip().startswith("2 trials") and "2 runs" in out  # never more than the budget
    assert "best trial" in out and "re-run on fresh seeds [1000]" in out and "against" in out
    assert " mm" in out and "000000" not in out  # rounded, with units
    with pytest.raises(SystemExit):
        main(["tune", str(f), "--sampler", "nope"])


def _fake_run_point(calls: list[dict], interrupt_at: int | None = None):
    """A stand-in for :func:`hiercon_mj.experiments.points.run_point` (the sampler is under test, not the
    runs): a smooth margin of the parameters; the ``interrupt_at``-th call (1-based) returns the row a worker
    returns on Ctrl-C."""

    def fake(task: dict) -> dict:
        calls.append(task)
        if interrupt_at is not None and len(calls) == interrupt_at:
            return {"point": task["key"], "seed": task["seed"], "status": "interrupted"}
        kv, kw = task["params"]["tracking.goto_k_v"], task["params"]["tracking.goto_k_omega"]
        margin = 0.01 - 0.001 * (math.log(kv / 2.0) ** 2 + (kw - 6.0) ** 2 / 16.0) - 1e-4 * task["seed"]
        return {"point": task["key"], "seed": task["seed"], "status": "ok", "spec_satisfied": True,
                "contracts.P1.margin": margin, **{f"param.{k}": v for k, v in task["params"].items()}}

    return fake


@pytest.mark.parametrize("sampler", ["random", "tpe", "qmc"])
@pytest.mark.parametrize("interrupt", [False, True])
def test_a_resumed_study_does_not_repeat_parameters(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                    sampler: str, interrupt: bool) -> None:
    # issue 29 item 1: a seeded sampler restarts its stream at every call, so a resumed study drew its first
    # trials again (TPE's 5 startup trials are its seeded random sampler's draws: trial 3 == trial 0).
    from hiercon_mj.experiments.tune import study as study_mod

    d = tiny(tune={"trials": 3, "sampler": sampler, "startup_trials": 5, "pruner": "none", "sampler_seed": 7})
    calls: list[dict] = []
    # stop after 3 trials (6 runs), or a Ctrl-C at the 7th run (trial 3's first seed): 3 finished
    monkeypatch.setattr(study_mod, "run_point", _fake_run_point(calls, 7 if interrupt else None))
    settings = tune_settings(d.tune, trials=4 if interrupt else 3)
    first = study_mod.run_tune(d, tmp_path, settings=settings, workers=0, progress=False, rerun_best=False,
                               figures=False)
    assert len(first.trials) == 3 and first.interrupted == interrupt
    monkeypatch.setattr(study_mod, "run_point", _fake_run_point(calls))
    again = study_mod.run_tune(d, tmp_path, settings=dataclasses.replace(settings, trials=10), workers=0,
                               progress=False, rerun_best=False, figures=False)
    assert len(again.trials) == 10 and not again.interrupted
    assert [t["params"] for t in again.trials[:3]] == [t["params"] for t in first.trials]
    points = [tuple(sorted(t["params"].items())) for t in again.trials]
    assert len(set(points)) == 10, points  # no two finished trials share parameters
    st = optuna.load_study(study_name=d.name, storage=f"sqlite:///{tmp_path / 'study.db'}")
    done = [t.params for t in st.trials if t.state.name in ("COMPLETE", "PRUNED")]
    assert len(done) == 10 and all(a != b for a, b in itertools.combinations(done, 2))
    # every run of the two calls was a distinct (point, seed): nothing ran twice
    assert len({c["key"] for c in calls}) == len(calls) - interrupt


def test_resumed_seed() -> None:
    import hashlib

    from hiercon_mj.experiments.tune.study import make_sampler, resumed_seed

    assert resumed_seed(7, 0) == 7  # a new study: the file's seed, as before
    want = int.from_bytes(hashlib.sha256(b"7:3").digest()[:4], "little")
    assert resumed_seed(7, 3) == want and resumed_seed(7, 4) != want and resumed_seed(8, 3) != want
    a = make_sampler(TuneSettings(sampler="random", sampler_seed=7), trials_before=3)
    b = optuna.samplers.RandomSampler(seed=want)
    dist = optuna.distributions.FloatDistribution(0.0, 1.0)
    sa, sb = optuna.create_study(sampler=a), optuna.create_study(sampler=b)
    assert [sa.ask({"x": dist}).params for _ in range(3)] == [sb.ask({"x": dist}).params for _ in range(3)]
