"""The evaluation harness (SPEC 7): metrics on hand-made trajectories, the harness and the CLI.

The harness runs here with local test policies only (defined below), so these tests do not depend
on the scripted baselines; the registry (``baselines.make`` / ``POLICIES``) is monkeypatched where
the CLI needs names.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

import baselines
from baselines import episode_metrics as em
from baselines import evaluate as ev
from baselines.base import Policy
from envs import make_config, rigid_body_sync_v0
from envs.core.constraints import ActionModel

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


# ---------------------------------------------------------------------- local test policies
class TowardNeighbours(Policy):
    """Drives each body toward its graph neighbours' offset targets and aligns attitudes, from the
    observation's ``neighbours`` block only (a passivity-like law, for tests)."""

    name = "toward"

    @classmethod
    def default_gains(cls):
        return {"k": 1.0}

    def twists(self, obs, infos):
        L = self.layout
        w = L.get(obs, "neighbours", "weight")
        v = self.gains["k"] * (w * L.get(obs, "neighbours", "offset")).sum(-2)
        A = L.get(obs, "neighbours", "attitude").reshape(obs.shape[:-1] + (-1, 3, 3))
        M = 0.5 * (A - np.swapaxes(A, -1, -2))
        sk = np.stack([M[..., 2, 1], M[..., 0, 2], M[..., 1, 0]], axis=-1)
        return np.concatenate([v, (w * sk).sum(-2)], axis=-1)


class Huddle(Policy):
    """Drives each body toward the bodies it senses nearby: collides on purpose."""

    name = "huddle"

    def twists(self, obs, infos):
        L = self.layout
        pos = L.get(obs, "nearby", "position") * L.get(obs, "nearby", "mask")
        v = 5.0 * pos.sum(-2)
        return np.concatenate([v, np.zeros_like(v)], axis=-1)


class Refuses(Policy):
    name = "refuses"

    def check_env(self):
        raise ValueError("refuses: needs m = 7 (test)")


class Recording:
    """Wraps a policy and keeps every action dict it returns."""

    name = "recording"

    def __init__(self, inner):
        self.inner, self.actions, self.resets = inner, [], 0

    def reset(self):
        self.resets += 1
        self.inner.reset()

    def act(self, observations, infos):
        a = self.inner.act(observations, infos)
        self.actions.append(a)
        return a


@pytest.fixture
def registry(monkeypatch):
    """A stand-in ``baselines.make`` / ``POLICIES`` with the local test policies."""
    table = {"toward": TowardNeighbours, "refuses": Refuses}

    def make(name, env, **gains):
        if name not in table:
            raise KeyError(f"unknown policy {name!r}")
        return table[name](env, **gains)

    monkeypatch.setattr(baselines, "make", make, raising=False)
    monkeypatch.setattr(baselines, "POLICIES", dict(table), raising=False)
    return table


# ---------------------------------------------------------------------- pure metrics
def test_time_to_sync_is_first_time_from_which_it_stays_synchronized():
    dt = 0.1
    e_R = np.zeros(7)
    # enters the band at k = 1, leaves at k = 2, re-enters for good at k = 4
    e_p = np.array([1.0, 0.05, 0.2, 0.2, 0.05, 0.01, 0.0])
    assert em.time_to_sync(e_p, e_R, 0.1, 0.05, dt) == pytest.approx(4 * dt)
    assert em.time_to_sync(np.zeros(5), np.zeros(5), 0.1, 0.05, dt) == 0.0
    # synchronized earlier but not at the end: never
    assert math.isnan(em.time_to_sync([1.0, 0.0, 0.0, 0.5], np.zeros(4), 0.1, 0.05, dt))
    # attitudes count too; the thresholds are strict
    e_R = np.array([0.0, 0.0, 0.0, 0.0, 0.05, 0.0, 0.0])
    assert em.time_to_sync(e_p, e_R, 0.1, 0.05, dt) == pytest.approx(5 * dt)
    assert math.isnan(em.time_to_sync([0.1], [0.0], 0.1, 0.05, dt))


def test_first_sync_is_the_first_synchronized_sample_and_the_share_after_it():
    dt = 0.1
    # enters the band at k = 1, leaves at k = 2-3, re-enters at k = 4: 4 of the 6 samples from
    # k = 1 on are synchronized
    e_p = np.array([1.0, 0.05, 0.2, 0.2, 0.05, 0.01, 0.0])
    first, frac = em.first_sync(e_p, np.zeros(7), 0.1, 0.05, dt)
    assert first == pytest.approx(1 * dt) and frac == pytest.approx(4 / 6)
    assert em.first_sync(np.zeros(3), np.zeros(3), 0.1, 0.05, dt) == (0.0, 1.0)
    # attitudes count too; the thresholds are strict; never synchronized gives NaN for both
    first, frac = em.first_sync(e_p, np.full(7, 0.05), 0.1, 0.05, dt)
    assert math.isnan(first) and math.isnan(frac)
    # a policy that syncs and then leaves for good still has a first time
    first, frac = em.first_sync([1.0, 0.0, 0.5, 0.5], np.zeros(4), 0.1, 0.05, dt)
    assert first == pytest.approx(dt) and frac == pytest.approx(1 / 3)


def test_effort_is_the_exact_integral_of_held_twists():
    rng = np.random.default_rng(3)
    T, n, dt = 7, 3, 0.05
    tw = rng.normal(size=(T, n, 6))
    manual = sum(dt * (np.dot(tw[t, i, :3], tw[t, i, :3]) + np.dot(tw[t, i, 3:], tw[t, i, 3:]))
                 for t in range(T) for i in range(n))
    assert em.effort_per_step(tw, dt).sum() == pytest.approx(manual, rel=1e-13)
    # a constant twist (v, w) held for time T dt costs n (|v|^2 + |w|^2) T dt
    const = np.broadcast_to(np.array([1.0, 2.0, 0.0, 0.0, 0.0, 3.0]), (T, n, 6))
    assert em.effort_per_step(const, dt).sum() == pytest.approx(n * 14.0 * T * dt, rel=1e-13)


def test_constraint_violation_is_zero_for_decoded_actions_and_sees_side_slip():
    am = ActionModel.build([0, 1, 2], planar=False, v_max=1.5, w_max=2.0)
    rng = np.random.default_rng(0)
    tw = am.decode(rng.uniform(-1, 1, size=(20, 3, 6)))
    assert em.constraint_violation(tw, am.forbidden).max() == 0.0
    bad = tw.copy()
    bad[4, 1, 1] = 0.3  # body 1 (m = 1, body y forbidden) side-slips
    bad[9, 2, 2] = -0.7  # body 2 (m = 2) moves along body z
    bad[9, 0, 1] = 5.0  # body 0 is holonomic: no violation
    viol = em.constraint_violation(bad, am.forbidden)
    assert viol[4] == pytest.approx(0.3) and viol[9] == pytest.approx(0.7)
    assert np.delete(viol, [4, 9]).max() == 0.0
    planar = ActionModel.build([2, 2], planar=True, v_max=1.0, w_max=1.0)
    tw = planar.decode(rng.uniform(-1, 1, size=(5, 2, 6)))
    assert em.constraint_violation(tw, planar.forbidden, planar=True).max() == 0.0
    tw[2, 0, 3] = 0.25  # roll rate in the planar variant
    assert em.constraint_violation(tw, planar.forbidden, planar=True)[2] == pytest.approx(0.25)


def test_clearances_and_collision_counts_match_brute_force():
    rng = np.random.default_rng(1)
    r = 0.2
    p = rng.uniform(-1, 1, size=(30, 3))
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    iu = np.triu_indices(30, 1)
    c, hits = em.body_clearance(p, r)
    assert c == pytest.approx(d[iu].min() - r, abs=1e-12)
    assert hits == int((d[iu] <= r).sum()) and hits > 0
    obst = np.array([[0.0, 0.0, 0.0, 0.3], [2.0, 0.0, 0.0, 0.5]])
    ds = np.linalg.norm(p[:, None] - obst[None, :, :3], axis=-1) - obst[:, 3]
    c, hits = em.obstacle_clearance(p, obst, r)
    assert c == pytest.approx(ds.min() - r, abs=1e-12)
    assert hits == int((ds <= r).sum())
    assert em.obstacle_clearance(p, np.zeros((0, 4)), r) == (math.inf, 0)
    # two bodies exactly r apart collide (SPEC 4: |p_i - p_j| <= r)
    assert em.body_clearance(np.array([[0.0, 0, 0], [0.25, 0, 0]]), 0.25)[1] == 1


def test_clearance_counts_stay_brute_force_on_ties_clumps_and_obstacle_blocks(monkeypatch):
    """The pair count is counted, not listed (a converged 8,000-body clump held 32M pairs in a
    set: 46 s, 5.7 GB), and obstacle distances go in blocks: both equal brute force, lattice
    ties at exactly r and blocks of any size included."""
    rng = np.random.default_rng(7)
    for trial in range(60):
        n = int(rng.integers(2, 50))
        p = rng.uniform(-1, 1, (n, 3)) * rng.choice([0.05, 1.0, 3.0])
        if trial % 3 == 0:
            p = np.round(p * 5) / 5  # sites 0.2 apart: pairs exactly at r = 0.2, 0.4
        r = float(rng.choice([0.2, 0.4]))
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(n, 1)]
        assert em.body_clearance(p, r)[1] == int((d <= r).sum())
        obst = np.c_[rng.uniform(-2, 2, (7, 3)), rng.uniform(0.1, 1.0, 7)]
        ds = np.linalg.norm(p[:, None] - obst[None, :, :3], axis=-1) - obst[:, 3]
        monkeypatch.setattr(em, "_BLOCK", int(rng.integers(1, 40)))
        assert em.obstacle_clearance(p, obst, r) == (float(ds.min()) - r, int((ds <= r).sum()))
    clump = rng.uniform(-0.04, 0.04, (8000, 3))
    assert em.body_clearance(clump, 0.2)[1] == 8000 * 7999 // 2


def _series(e_p, e_R, obstacle_hits=None, seed=0, dt=0.5):
    T1 = len(e_p)
    oh = np.zeros(T1, np.int64) if obstacle_hits is None else np.asarray(obstacle_hits)
    return em.EpisodeSeries(
        seed=seed, dt=dt, e_p=np.asarray(e_p, float), e_R=np.asarray(e_R, float),
        potential=np.linspace(3.0, 1.0, T1), body_clearance=np.full(T1, 0.4),
        obstacle_clearance=np.linspace(1.0, -0.01 if oh.any() else 0.2, T1),
        body_hits=np.zeros(T1, np.int64), obstacle_hits=oh, effort=np.full(T1 - 1, 0.5),
        violation=np.zeros(T1 - 1), env_collisions=int(oh.sum()))


def test_success_needs_synchronization_at_the_end_and_no_collision():
    cfg = make_config("sync")  # eps_p = 0.1, eps_R = 0.05
    ok = em.summarize(_series([1.0, 0.05, 0.01], [0.5, 0.01, 0.0]), cfg)
    assert ok["success"] and ok["synchronized"] and ok["time_to_sync"] == pytest.approx(0.5)
    assert ok["effort"] == pytest.approx(1.0) and ok["effort_per_body"] == pytest.approx(0.25)
    # first synchronized at sample 1 (e_p 0.05 < 0.1, e_R 0.01 < 0.05): steps 1 -> 2 after it
    assert ok["effort_after_first_sync"] == pytest.approx(0.5)
    assert ok["max_potential_increase"] < 0 and ok["steps"] == 2
    lost = em.summarize(_series([1.0, 0.05, 0.2], [0.0, 0.0, 0.0]), cfg)
    assert not lost["success"] and math.isnan(lost["time_to_sync"])
    never = em.summarize(_series([1.0, 0.5, 0.2], [0.0, 0.0, 0.0]), cfg)
    assert never["effort_after_first_sync"] == 0.0
    hit = em.summarize(_series([1.0, 0.05, 0.01], [0.0, 0.0, 0.0], obstacle_hits=[0, 0, 1]), cfg)
    assert hit["synchronized"] and hit["collided"] and not hit["success"]
    assert hit["obstacle_collisions"] == 1 and hit["body_collisions"] == 0
    # body collisions are off in sync: the clearance is the (hand-made) obstacle one
    assert hit["min_clearance"] == pytest.approx(-0.01)


def test_aggregate_medians_rates_and_iqr():
    cfg = make_config("sync")
    rows = [em.summarize(_series([1.0] * k + [0.0] * (6 - k), [0.0] * 6, seed=k), cfg)
            for k in (1, 2, 3, 4)]
    rows.append(em.summarize(_series([1.0] * 6, [0.0] * 6, seed=9), cfg))  # never syncs
    s = em.aggregate(rows)
    assert s["episodes"] == 5 and s["success_rate"] == pytest.approx(0.8)
    tts = np.array([1, 2, 3, 4]) * 0.5
    assert s["time_to_sync_median"] == pytest.approx(np.median(tts))
    assert s["time_to_sync_q25"] == pytest.approx(np.percentile(tts, 25))
    assert s["time_to_sync_q75"] == pytest.approx(np.percentile(tts, 75))
    assert s["collision_rate"] == 0.0 and s["effort_mean"] == pytest.approx(2.5)
    with pytest.raises(ValueError, match="no episodes"):
        em.aggregate([])


def test_aggregate_totals_and_maxima_read_every_row():
    """collisions_total sums the collisions of every episode (not the episodes that had one),
    and the largest constraint violation and potential increase are over all episodes, not the
    last one's."""
    cfg = make_config("sync")
    rows = [em.summarize(_series([1.0, 0.5, 0.2], [0.0] * 3, seed=k), cfg) for k in range(3)]
    rows[0] = dict(rows[0], collisions=3, constraint_violation=0.7, max_potential_increase=2.0)
    rows[1] = dict(rows[1], collisions=0, constraint_violation=0.1)
    rows[2] = dict(rows[2], collisions=2, constraint_violation=0.0)
    s = em.aggregate(rows)
    assert s["collisions_total"] == 5
    assert s["constraint_violation_max"] == 0.7 and s["max_potential_increase"] == 2.0


# ---------------------------------------------------------------------- the harness
def test_recorder_agrees_with_the_env_along_an_episode():
    """Recomputed clearance equals the env's (below its cap), twists are the decoded actions."""
    env = rigid_body_sync_v0.parallel_env("formation_obstacles", max_steps=40)
    pol = TowardNeighbours(env)
    obs, infos = env.reset(seed=2)
    rec = em.EpisodeRecorder(env, 2)
    rec.sample(infos)
    cfg = env.unwrapped.config
    cap = cfg.sensing_radius - cfg.collision_radius
    decoded = []
    while env.agents:
        acts = pol.act(obs, infos)
        pad = np.zeros((cfg.n_agents, 6))
        for i, a in enumerate(env.possible_agents):
            pad[i, : len(acts[a])] = acts[a]
        decoded.append(env.unwrapped.action_model.decode(pad))
        obs, _, _, _, infos = env.step(acts)
        rec.sample(infos)
        env_min = min(infos[a]["min_clearance"] for a in env.possible_agents)
        s = rec._rows[-1]
        ours = min(s[3], s[4], cap)  # collisions on: bodies and obstacles count; env caps
        assert ours == pytest.approx(env_min, abs=1e-9)
    series = rec.finish()
    assert series.steps == len(decoded) and series.env_collisions > 0  # seed 2 hits an obstacle
    np.testing.assert_allclose(series.effort, em.effort_per_step(np.array(decoded), cfg.dt),
                               rtol=1e-12)
    assert series.potential[-1] == infos["body_0"]["potential"]


def test_evaluate_runs_episodes_deterministically_and_writes_files(tmp_path):
    kw = {"overrides": {"max_steps": 60}, "keep_poses": 1}
    res = ev.evaluate("sync", TowardNeighbours, [0, 1], **kw)
    again = ev.evaluate("sync", TowardNeighbours, [0, 1], **kw)
    assert res.to_json() == again.to_json()
    for a, b in zip(res.series, again.series):
        assert np.array_equal(a.e_p, b.e_p) and np.array_equal(a.positions, b.positions)
    other = ev.evaluate("sync", TowardNeighbours, [2], **kw)
    assert other.rows[0]["initial_potential"] != res.rows[0]["initial_potential"]
    assert [r["seed"] for r in res.rows] == [0, 1] and res.policy == "toward"
    assert all(r["steps"] == 60 for r in res.rows)
    assert res.summary["constraint_violation_max"] == 0.0
    assert res.series[0].positions.shape == (61, 4, 3) and res.series[1].positions is None

    written = res.save(str(tmp_path), gif=False)
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["summary"]["episodes"] == 2 and data["scenario"] == "sync"
    assert data["episodes"][0]["seed"] == 0 and data["config"]["max_steps"] == 60
    rows = list(csv.DictReader(io.StringIO((tmp_path / "episodes.csv").read_text())))
    assert [int(r["seed"]) for r in rows] == [0, 1]
    assert float(rows[1]["final_e_p"]) == pytest.approx(res.rows[1]["final_e_p"], rel=1e-12)
    for stem in ("position_error", "attitude_error", "potential", "trajectory"):
        img = iio.imread(tmp_path / f"{stem}.png")
        assert img.ndim == 3 and img.shape[0] > 100
    # plain rendezvous: nothing counts as a collision, so no clearance plot
    assert not (tmp_path / "clearance.png").exists()
    assert str(tmp_path / "trajectory.png") in written
    npz = np.load(tmp_path / "series.npz")
    assert npz["e_p"].shape == (2, 61) and np.array_equal(npz["seeds"], [0, 1])


def test_evaluate_counts_collisions_and_calls_reset_per_episode():
    rec = Recording(None)

    def factory(env):
        rec.inner = Huddle(env)
        return rec

    res = ev.evaluate("crowd", factory, [0, 1], overrides={"max_steps": 200})
    assert rec.resets == 2 and res.policy == "recording"
    for row in res.rows:
        assert row["collided"] and not row["success"] and row["steps"] < 200
        assert row["body_collisions"] > 0 and row["min_clearance"] <= 0
        # the env counts bodies in collision, the metric counts pairs: each pair holds 2 bodies
        assert row["body_collisions"] <= row["env_collisions"] <= 2 * row["body_collisions"]
    assert res.summary["collision_rate"] == 1.0
    assert res.summary["body_collision_rate"] == 1.0
    assert sum(r["steps"] for r in res.rows) == len(rec.actions)


def test_evaluate_resolves_names_lazily_and_reports_refusals(registry):
    res = ev.evaluate("sync", "toward", [0], overrides={"max_steps": 5}, gains={"k": 2.0})
    assert res.policy == "toward" and res.rows[0]["steps"] == 5
    with pytest.raises(ev.PolicyNotApplicable, match="m = 7"):
        ev.evaluate("sync", "refuses", [0])
    with pytest.raises(TypeError, match="policy must be"):
        ev.evaluate("sync", 42, [0])
    env = rigid_body_sync_v0.parallel_env("sync")
    with pytest.raises(ValueError, match="gains apply"):
        ev.evaluate("sync", TowardNeighbours(env), [0], gains={"k": 1.0})
    with pytest.raises(ValueError, match="seeds is empty"):
        ev.evaluate("sync", "toward", [])
    md, results = ev.results_table(["sync"], ["all"], episodes=2, overrides={"max_steps": 20},
                                   progress=False)
    assert isinstance(results[1], ev.NotApplicable) and "m = 7" in results[1].reason
    assert "| sync | toward | 2 |" in md and "sync / refuses: refuses: needs m = 7" in md


def test_gif_frames_through_a_renderer(tmp_path, monkeypatch):
    res = ev.evaluate("sync", TowardNeighbours, [0], overrides={"max_steps": 30})

    steps = []

    class FakeRenderer:
        def __init__(self, cfg, p0):
            self.calls = 0

        def rgb(self, p, R, step=None):  # distinct frames (a GIF writer merges identical ones)
            self.calls += 1
            steps.append(step)
            img = np.zeros((24, 32, 3), np.uint8)
            img[: self.calls, :, 0] = 255
            return img

    n = res.gif(str(tmp_path / "a.gif"), max_frames=8, renderer_factory=FakeRenderer)
    frames = iio.imread(tmp_path / "a.gif", index=None)
    assert n == frames.shape[0] and 8 <= n <= 9 and frames.shape[1:3] == (24, 32)
    # every frame is told its step, for the title "step k   t = k dt"
    assert steps[0] == 0 and steps[-1] == 30 and steps == sorted(steps)
    monkeypatch.setitem(sys.modules, "envs.render", None)  # renderer missing: clear error
    with pytest.raises(RuntimeError, match="envs.render.Renderer"):
        res.gif(str(tmp_path / "b.gif"))


# ---------------------------------------------------------------------- the CLI
def test_cli_single_and_all(tmp_path, registry, capsys):
    out = tmp_path / "one"
    argv = ["--scenario", "sync", "--policy", "toward", "--episodes", "2", "--seed", "3",
            "--out", str(out), "--override", "max_steps=25", "--gain", "k=0.5", "--quiet"]
    assert ev.main(argv) == 0
    text = capsys.readouterr().out
    assert "sync / toward: 2 episodes, seeds 3..4" in text and "success rate" in text
    data = json.loads((out / "summary.json").read_text())
    assert data["seeds"] == [3, 4] and data["overrides"] == {"max_steps": 25}
    assert (out / "episodes.csv").exists() and (out / "position_error.png").exists()

    out = tmp_path / "all"
    assert ev.main(["--scenario", "sync", "--policy", "all", "--episodes", "2", "--out",
                    str(out), "--override", "max_steps=20", "--no-plots", "--quiet"]) == 0
    md = (out / "results.md").read_text()
    assert "| sync | toward |" in md and "not applicable" in md.lower()
    assert (out / "sync" / "toward" / "summary.json").exists()
    assert ev.main(["--policy", "toward", "--override", "max_step=3", "--quiet"]) == 2
    assert "did you mean 'max_steps'" in capsys.readouterr().err
    assert ev.main(["--policy", "refuses", "--quiet"]) == 1


class Abstract(Policy):
    """Overrides none of twists, act_array, act: its act would raise NotImplementedError."""

    name = "abstract"

    def check_env(self):
        raise ValueError("abstract: fits no env (test)")


class ActsOnly(Abstract):
    check_env = Policy.check_env

    def act(self, observations, infos=None):
        return {a: np.zeros(6, dtype=np.float32) for a in observations}


def test_a_policy_that_implements_no_act_is_refused_when_resolved():
    env = rigid_body_sync_v0.parallel_env("sync")
    built = ActsOnly(env)  # overrides act only: a policy
    assert ev.resolve_policy(built, env) is built
    for spec in (Abstract, lambda env: Policy(env), Policy(env)):
        with pytest.raises(TypeError, match="is abstract: .* does not implement act"):
            ev.resolve_policy(spec, env)
    # the class is refused before it is built: not "not applicable" from its check_env
    with pytest.raises(TypeError, match="'abstract' is abstract: test_evaluate.Abstract does not"):
        ev.evaluate("sync", Abstract, [0])


def test_cli_as_a_module_with_a_factory_path(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([HERE, ROOT]))
    cmd = [sys.executable, "-m", "baselines.evaluate", "--scenario", "sync", "--policy",
           "test_evaluate:TowardNeighbours", "--episodes", "2", "--out", str(tmp_path),
           "--override", "max_steps=15"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    assert "sync / toward: 2 episodes" in proc.stdout
    assert proc.stderr.count("episode ") == 2  # one progress line per episode
    assert json.loads((tmp_path / "summary.json").read_text())["summary"]["episodes"] == 2


def test_baselines_evaluate_is_callable_as_the_issue_spells_it():
    import baselines

    res = baselines.evaluate("sync", "passivity", [0], overrides={"max_steps": 5}, record=False)
    assert res.policy == "passivity" and len(res.rows) == 1
    direct = baselines.evaluate.evaluate("sync", "passivity", [0], overrides={"max_steps": 5},
                                         record=False)
    assert res.rows == direct.rows


# ---------------------------------------------------------------------- units and numbers
def test_summary_labels_carry_units_and_meanings():
    res = ev.evaluate("formation_obstacles", TowardNeighbours, [0], overrides={"max_steps": 10})
    text = res.table()
    for words in ("success rate", "synchronized at the end, no collision",
                  "final position spread e_p (m)", "final attitude spread e_R (rad)",
                  "min clearance (m)", "effort per body (m^2/s + rad^2/s)",
                  "sum over steps of (|v|^2 + |w|^2) dt", "first synchronized (s)",
                  "synchronized after it"):
        assert words in text, words
    md, _ = ev.results_table(["sync"], [TowardNeighbours], episodes=1,
                             overrides={"max_steps": 5}, progress=False)
    assert "success: synchronized at the end of the episode" in md and "(m)" in md


def test_help_lists_scenarios_policies_and_defaults(capsys):
    from envs import SCENARIOS

    with pytest.raises(SystemExit) as done:
        ev.main(["--help"])
    assert done.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    for name in list(SCENARIOS) + list(baselines.POLICIES):
        assert name in text, name
    assert "(default: 10)" in text and "(default: 0)" in text and "--resume" in text


def test_csv_has_no_float_noise_and_reads_back_exactly(tmp_path):
    cfg = make_config("sync")
    e_p = np.r_[np.ones(141), np.zeros(10)]  # synchronized from step 141: 141 * 0.05
    row = em.summarize(_series(e_p, np.zeros(151), dt=0.05), cfg)
    assert 141 * 0.05 == 7.050000000000001 and row["time_to_sync"] == 7.05
    res = ev.evaluate("formation_obstacles", TowardNeighbours, [0, 1],
                      overrides={"max_steps": 30}, out=str(tmp_path / "run"))
    text = (tmp_path / "run" / "episodes.csv").read_text()
    back = [em.row_from_strings(r) for r in csv.DictReader(io.StringIO(text))]
    for rec, got, want in zip(csv.DictReader(io.StringIO(text)), back, res.rows):
        for k in em.ROW_FIELDS:
            assert (got[k] == want[k]) or (math.isnan(got[k]) and math.isnan(want[k])), k
            mantissa = rec[k].split("e")[0].replace("-", "").replace(".", "").lstrip("0")
            assert len(mantissa) <= 12, (k, rec[k])


def test_final_potential_is_never_negative():
    env = rigid_body_sync_v0.parallel_env("sync", max_steps=5)
    _, infos = env.reset(seed=0)
    rec = em.EpisodeRecorder(env, 0)
    rec.sample({a: dict(i, potential=-9.1e-15) for a, i in infos.items()})  # kernel rounding
    env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
    rec.sample({a: dict(i, potential=-1e-16) for a, i in infos.items()})
    row = em.summarize(rec.finish(), env.unwrapped.config)
    assert row["initial_potential"] == 0.0 and row["final_potential"] == 0.0


# ---------------------------------------------------------------------- output directory
class Interrupting(TowardNeighbours):
    """Interrupts (as Ctrl-C does) at the reset of episode ``stop + 1`` of its process."""

    name = "toward"
    stop = 3
    resets = 0

    def reset(self):
        type(self).resets += 1
        if type(self).resets > self.stop:
            raise KeyboardInterrupt


def _cli(out, *extra, episodes=3):
    return ["--scenario", "formation_obstacles", "--policy", "toward", "--episodes",
            str(episodes), "--seed", "2", "--out", str(out), "--override", "max_steps=25",
            "--quiet", *extra]


def _err_line(capsys):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: "), err
    return err


def test_out_that_is_a_file_or_unwritable_is_refused_before_any_episode(tmp_path, capsys,
                                                                       registry):
    registry["toward"] = Interrupting
    Interrupting.stop, Interrupting.resets = 0, 0  # any episode would interrupt
    afile = tmp_path / "results.txt"
    afile.write_text("mine\n")
    assert ev.main(_cli(afile)) == 2
    assert "is a file, not a directory" in _err_line(capsys)
    assert ev.main(_cli(afile / "sub")) == 2
    assert "cannot be written" in _err_line(capsys)
    assert Interrupting.resets == 0 and afile.read_text() == "mine\n"
    with pytest.raises(ev.OutputError, match="is a file"):
        ev.evaluate("sync", Interrupting, [0], out=str(afile))
    dangling = tmp_path / "gone"
    dangling.symlink_to(tmp_path / "nowhere")
    assert ev.main(_cli(dangling)) == 2
    assert "is a symlink to a missing" in _err_line(capsys)  # it read "File exists"


def test_rows_are_written_as_episodes_finish_and_resume_matches_a_straight_run(
        tmp_path, capsys, registry):
    registry["toward"] = Interrupting
    Interrupting.stop, Interrupting.resets = 3, 0
    assert ev.main(_cli(tmp_path / "cut", episodes=5)) == 130  # interrupted in episode 4
    assert "continue with --resume" in capsys.readouterr().err
    rows = list(csv.DictReader(open(tmp_path / "cut" / "episodes.csv")))
    assert [int(r["seed"]) for r in rows] == [2, 3, 4]
    assert sorted(os.listdir(tmp_path / "cut" / "series")) == [f"seed_{s}.npz" for s in (2, 3, 4)]
    assert not (tmp_path / "cut" / "summary.json").exists()

    registry["toward"] = TowardNeighbours
    assert ev.main(_cli(tmp_path / "cut", episodes=5)) == 2  # not empty: neither flag
    assert "--resume" in _err_line(capsys)
    assert ev.main(_cli(tmp_path / "cut", "--resume", episodes=5)) == 0
    assert ev.main(_cli(tmp_path / "straight", episodes=5)) == 0
    cut, straight = tmp_path / "cut", tmp_path / "straight"
    assert (cut / "summary.json").read_text() == (straight / "summary.json").read_text()
    assert (cut / "episodes.csv").read_text() == (straight / "episodes.csv").read_text()
    a, b = np.load(cut / "series.npz"), np.load(straight / "series.npz")
    for key in b.files:
        np.testing.assert_array_equal(a[key], b[key])
    assert sorted(os.listdir(cut)) == sorted(os.listdir(straight))
    # a resume of a different run is refused, naming what differs
    other = _cli(cut, "--resume", episodes=5)
    other[other.index("max_steps=25")] = "max_steps=26"
    assert ev.main(other) == 2
    assert "holds another run (overrides" in _err_line(capsys)
    # and one whose episodes.csv has seeds outside the new range
    assert ev.main(_cli(cut, "--resume", episodes=2)) == 2
    assert "outside this run's seeds" in _err_line(capsys)


def test_a_torn_last_row_is_run_again_on_resume(tmp_path, registry):
    out = tmp_path / "torn"
    assert ev.main(_cli(out, episodes=2)) == 0
    with open(out / "episodes.csv", "a") as f:
        f.write("4,True,Tr")  # an interruption mid-write
    assert ev.main(_cli(out, "--resume", episodes=3)) == 0
    assert [int(r["seed"]) for r in csv.DictReader(open(out / "episodes.csv"))] == [2, 3, 4]


def _tree(root):
    return {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_overwrite_replaces_this_tools_run_and_refuses_a_directory_holding_more(
        tmp_path, capsys, registry):
    out = tmp_path / "out"
    assert ev.main(_cli(out)) == 0  # formation_obstacles: writes clearance.png
    (out / "notes.txt").write_text("mine\n")
    (out / "episode.gif").write_bytes(b"GIF89a old")  # as if an earlier run had --gif
    before = _tree(out)
    second = ["--scenario", "sync", "--policy", "toward", "--episodes", "2", "--out", str(out),
              "--override", "max_steps=20", "--quiet"]
    assert ev.main(second) == 2  # refused: everything as it was
    assert "is not empty" in _err_line(capsys)
    assert _tree(out) == before
    assert ev.main(second + ["--overwrite"]) == 2  # a file of someone else's: nothing deleted
    assert "did not write (notes.txt)" in _err_line(capsys)
    assert _tree(out) == before
    (out / "notes.txt").unlink()
    assert ev.main(second + ["--overwrite"]) == 0
    assert not (out / "episode.gif").exists() and not (out / "clearance.png").exists()
    assert json.loads((out / "summary.json").read_text())["scenario"] == "sync"
    assert sorted(os.listdir(out / "series")) == ["seed_0.npz", "seed_1.npz"]
    assert ev.main(second + ["--overwrite", "--resume"]) == 2
    assert "not both" in _err_line(capsys)


def _table_cli(out, *extra, episodes=1):
    return ["--table", "--scenario", "sync", "--policy", "toward", "--episodes", str(episodes),
            "--out", str(out), "--override", "max_steps=5", "--quiet", "--no-plots", *extra]


def test_table_resume_refuses_a_directory_holding_no_table(tmp_path, capsys, registry):
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "results.md").write_text("MY NOTES\n")
    assert ev.main(_table_cli(notes, "--resume")) == 2
    assert "holds no run of this tool to resume" in _err_line(capsys)
    assert (notes / "results.md").read_text() == "MY NOTES\n"
    assert os.listdir(notes) == ["results.md"]
    # one pair's run is not a table either
    single = tmp_path / "single"
    assert ev.main(["--scenario", "sync", "--policy", "toward", "--episodes", "1", "--out",
                    str(single), "--override", "max_steps=5", "--quiet", "--no-plots"]) == 0
    before = _tree(single)
    assert ev.main(_table_cli(single, "--resume")) == 2
    assert "holds another run (tool 'baselines.evaluate'" in _err_line(capsys)
    assert _tree(single) == before
    # a table resumes, a table of other pairs does not
    table = tmp_path / "table"
    assert ev.main(_table_cli(table)) == 0
    assert json.loads((table / "run.json").read_text())["tool"] == ev.TABLE_TOOL
    assert ev.main(_table_cli(table, "--resume", episodes=2)) == 0
    assert "| 2 |" in (table / "results.md").read_text()
    assert ev.main(_table_cli(table, "--resume", "--scenario", "crowd")) == 2
    assert "holds another run (scenarios" in _err_line(capsys)


def test_overwrite_refuses_a_directory_holding_anything_but_this_tools_run(tmp_path, capsys,
                                                                           registry):
    # files other tools (and people) wrote, under names this tool also uses
    proj = tmp_path / "proj"
    for rel in ("docs/SPEC.md", "results.md", "docs/results/sync/toward/run.json",
                "docs/results/sync/toward/summary.json", "a/b/series/seed_0.npz"):
        (proj / rel).parent.mkdir(parents=True, exist_ok=True)
        (proj / rel).write_text("theirs\n")
    before = _tree(proj)
    assert ev.main(_table_cli(proj, "--overwrite")) == 2
    err = _err_line(capsys)
    assert "did not write" in err and "docs/SPEC.md" in err and repr(str(proj)) in err
    assert _tree(proj) == before
    single = _cli(proj, "--overwrite")
    assert ev.main(single) == 2 and "did not write" in _err_line(capsys)
    assert _tree(proj) == before
    # files laid out as a table's, but no run.json of a table: not this tool's run
    (proj / "docs").rename(tmp_path / "docs")
    assert ev.main(_table_cli(proj, "--overwrite")) == 2
    assert "holds no run of baselines.evaluate --table" in _err_line(capsys)
    assert sorted(p.name for p in proj.rglob("*") if p.is_file()) == ["results.md",
                                                                    "seed_0.npz"]
    # a table and a single run do not overwrite each other ...
    table, one = tmp_path / "table", tmp_path / "one"
    assert ev.main(_table_cli(table)) == 0 and ev.main(_cli(one)) == 0
    kept = _tree(table), _tree(one)
    assert ev.main(_cli(table, "--overwrite")) == 2 and "did not write" in _err_line(capsys)
    assert ev.main(_table_cli(one, "--overwrite")) == 2 and "did not write" in _err_line(capsys)
    assert (_tree(table), _tree(one)) == kept
    # ... and each replaces its own earlier run, every file of it
    (table / "sync" / "toward" / "episode.gif").write_bytes(b"GIF89a old")
    assert ev.main(_table_cli(table, "--overwrite", "--override", "max_steps=6")) == 0
    assert not (table / "sync" / "toward" / "episode.gif").exists()
    assert json.loads((table / "run.json").read_text())["overrides"] == {"max_steps": 6}


def test_result_files_get_the_mode_a_plain_open_gives(tmp_path, registry):
    old = os.umask(0o027)
    try:
        assert ev.main(_cli(tmp_path / "out", episodes=1)) == 0
    finally:
        os.umask(old)
    modes = {p.relative_to(tmp_path / "out").as_posix(): p.stat().st_mode & 0o777
             for p in (tmp_path / "out").rglob("*") if p.is_file()}
    for name in ("run.json", "episodes.csv", "summary.json", "series/seed_2.npz"):
        assert modes.pop(name) == 0o640, name
    assert set(modes.values()) == {0o640}  # the plots, series.npz


def test_overwrite_clears_every_file_the_tool_writes(tmp_path):
    from baselines.output import clear_run

    one, table = tmp_path / "one", tmp_path / "table"
    res = ev.evaluate("formation_obstacles", TowardNeighbours, [0, 1],
                      overrides={"max_steps": 20}, out=str(one))
    res.save(str(one))

    class Blank:
        def __init__(self, cfg, p0):
            self.k = 0

        def rgb(self, p, R, step=None):
            self.k += 1
            return np.full((8, 8, 3), self.k, np.uint8)

    res.gif(str(one / "episode.gif"), renderer_factory=Blank)
    ev.results_table(["formation_obstacles"], [TowardNeighbours], episodes=1,
                     overrides={"max_steps": 5}, out=str(table), progress=False)
    for out, layout, tool in ((one, ev.RUN_LAYOUT, "baselines.evaluate"),
                              (table, ev.TABLE_LAYOUT, ev.TABLE_TOOL)):
        assert len(list(out.rglob("*.*"))) >= 4
        clear_run(str(out), layout, tool)
        assert os.listdir(out) == []


def test_save_refuses_a_directory_holding_another_run(tmp_path):
    res = ev.evaluate("sync", TowardNeighbours, [0], overrides={"max_steps": 5})
    (tmp_path / "notes.txt").write_text("mine\n")
    with pytest.raises(ev.OutputError, match="holds no run of this tool"):
        res.save(str(tmp_path))
    other = ev.evaluate("sync", TowardNeighbours, [0], overrides={"max_steps": 6})
    other.save(str(tmp_path / "a"))
    with pytest.raises(ev.OutputError, match="holds another run"):
        res.save(str(tmp_path / "a"))
    res.save(str(tmp_path / "a"), overwrite=True)
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["overrides"] == \
        {"max_steps": 5}


def test_policy_names_become_safe_path_components(tmp_path):
    from baselines.output import safe_component

    for name, want in (("../../evil", "_.._evil"), ("..", "_"), ("", "_"), ("a/b\\c", "a_b_c"),
                       ("/abs", "_abs"), (".hidden", "hidden"), ("ok-name_1.2", "ok-name_1.2")):
        assert safe_component(name) == want, name

    class Evil(TowardNeighbours):
        name = "../../evil"

    root = tmp_path / "deep" / "out"
    ev.results_table(["sync"], [Evil, Evil], episodes=1, overrides={"max_steps": 5},
                     out=str(root), plots=False, progress=False)
    assert sorted(os.listdir(tmp_path)) == ["deep"] and os.listdir(tmp_path / "deep") == ["out"]
    # the second pair of the same name gets its own directory, not the first one's
    assert sorted(os.listdir(root / "sync")) == ["_.._evil", "_.._evil-2"]
    for p in root.rglob("*"):
        assert os.path.realpath(p).startswith(os.path.realpath(root) + os.sep)


# ---------------------------------------------------------------------- seeds
@pytest.mark.parametrize("seeds", [[-1], [0, -3], [True], [1.5], ["2"], range(-3, 2),
                                   iter([0, -1])],
                         ids=lambda s: "iter([0, -1])" if iter(s) is s else repr(s))
def test_bad_seeds_are_a_valueerror_naming_the_seed(seeds):
    with pytest.raises(ValueError, match=r"evaluate: seed must be an integer >= 0, got "):
        ev.evaluate("sync", TowardNeighbours, seeds, overrides={"max_steps": 3}, record=False)


@pytest.mark.parametrize("seeds", [[3, 3], [0, 1, np.int64(0)], iter([5, 6, 5])],
                         ids=["list", "numpy-int", "iterator"])
def test_a_seed_given_twice_is_refused_naming_it_and_both_places(seeds, tmp_path):
    """Each seed is one episode: a repeat would be counted twice in the summary while its
    series file is written twice, the second replacing the first."""
    with pytest.raises(ValueError, match=r"evaluate: seed (3|0|5) is given twice \(seeds\[0\] "
                                         r"and seeds\[(1|2)\]\)"):
        ev.evaluate("sync", TowardNeighbours, seeds, overrides={"max_steps": 3},
                    out=str(tmp_path / "r"))


@pytest.mark.parametrize("keep", [-1, 1.5, True, "2"])
def test_a_bad_keep_poses_is_refused_naming_it(keep):
    with pytest.raises(ValueError, match=r"keep_poses must be an integer >= 0"):
        ev.evaluate("sync", TowardNeighbours, [0], overrides={"max_steps": 3}, keep_poses=keep)


@pytest.mark.parametrize("gain, words", [
    ("k_p=abc", "--gain k_p: expected a real number, got 'abc'"),
    ("k_p=True", "--gain k_p: expected a real number, got 'True'"),
    ("k_p=1e400", "passivity: gain k_p must be a finite real number >= 0 and <= 1e+12, got inf"),
    ("k_p=-1", "passivity: gain k_p must be a finite real number >= 0 and <= 1e+12, got -1"),
])
def test_a_bad_gain_exits_2_naming_it_before_any_episode(gain, words, tmp_path, capsys):
    out = tmp_path / "out"
    for table in ([], ["--table"]):
        code = ev.main(["--scenario", "sync", "--policy", "passivity", "--episodes", "1",
                        "--gain", gain, "--out", str(out), "--quiet", *table])
        assert code == 2 and words in _err_line(capsys)
        assert not out.exists() or os.listdir(out) == []


@pytest.mark.parametrize("argv, words", [
    (["--seed", "-3"], "--seed must be an integer >= 0, got -3"),
    (["--seed", "1.5"], "argument --seed: invalid int value: '1.5'"),
    (["--episodes", "0"], "--episodes must be in [1, 1000000000], got 0"),
    (["--episodes", "99999999999999999999"], "--episodes must be in [1, 1000000000]"),
    (["--resume"], "need --out"),
    (["--gif"], "--gif needs --out"),
    (["--bogus"], "unrecognized arguments: --bogus"),
])
def test_bad_cli_arguments_exit_2_with_one_line(argv, words, capsys, registry):
    try:
        code = ev.main(["--policy", "toward", "--quiet", *argv])
    except SystemExit as done:  # argparse's own checks
        code = done.code
    assert code == 2
    assert words in _err_line(capsys)


def test_seeds_are_drawn_lazily(tmp_path, registry):
    drawn = []

    def seeds():
        for s in range(1000):
            drawn.append(s)
            yield s

    Interrupting.stop, Interrupting.resets = 2, 0
    with pytest.raises(KeyboardInterrupt):
        ev.evaluate("sync", Interrupting, seeds(), overrides={"max_steps": 3}, record=False)
    assert len(drawn) <= 3
    # the CLI with a billion episodes starts at once, and keeps the rows it finished
    registry["toward"] = Interrupting
    Interrupting.resets = 0
    assert ev.main(["--scenario", "sync", "--policy", "toward", "--episodes", str(10**9),
                    "--out", str(tmp_path), "--override", "max_steps=3", "--quiet"]) == 130
    assert len(list(csv.DictReader(open(tmp_path / "episodes.csv")))) == 2


@pytest.mark.parametrize("scenario", ["formation_obstacles", "crowd", "unicycle"])
def test_trajectory_plot_has_one_scale_a_legend_and_the_target_formation(tmp_path, scenario):
    from baselines import plots

    res = ev.evaluate(scenario, TowardNeighbours, [0], overrides={"max_steps": 30})
    pos, cfg = res.series[0].positions, res.cfg
    fig = plots.plot_trajectory(pos, cfg, str(tmp_path / "t.png"), title="t")
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[:3] == ["start", "end", "target formation (at the final mean)"]
    assert ("obstacle" in labels) == (len(cfg.obstacles) > 0)
    # the target: the formation -d_i around the final mean of p_i + d_i
    d = np.asarray(cfg.offsets)
    target = (pos[-1] + d).mean(axis=0) - d
    (marks,) = [c for c in ax.collections if c.get_gid() == "target"]
    drawn = np.asarray(marks._offsets3d).T if not cfg.planar else marks.get_offsets()
    np.testing.assert_allclose(drawn, target[:, : drawn.shape[1]], atol=1e-12)
    if cfg.planar:
        assert ax.get_aspect() == 1.0
    else:
        spans = np.array([np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim()), np.ptp(ax.get_zlim())])
        box = np.asarray(ax.get_box_aspect())
        np.testing.assert_allclose(spans / box, spans[0] / box[0], rtol=1e-9)  # one scale
        assert ax.get_zlabel() == "z" and len(ax.get_zticks()) <= 5


_ABSTRACT = ("policy 'baselines.base:Policy' is abstract: baselines.base.Policy does not "
             "implement act (a baselines.base.Policy must override one of twists, act_array, "
             "act)")


@pytest.mark.parametrize("argv, words", [
    (["--table", "--scenario", "sync", "--scenario", "nope", "--policy", "toward"],
     "unknown scenario 'nope'"),
    (["--table", "--scenario", "sync", "--policy", "toward", "--override", "foo=1"],
     "unknown config field 'foo'"),
    (["--table", "--scenario", "sync", "--policy", "builtins:str"],
     "policy factory 'str' returned a str, not an object with act"),
    (["--scenario", "sync", "--policy", "builtins:str"], "returned a str"),
    (["--scenario", "sync", "--policy", ":x"], "policy ':x': expected 'pkg.module:attr'"),
    (["--scenario", "sync", "--policy", "baselines.evaluate:main"],
     "policy factory 'baselines.evaluate:main' raised TypeError when called as factory(env): "),
    (["--scenario", "sync", "--policy", "baselines.base:Policy"], _ABSTRACT),
    (["--table", "--scenario", "sync", "--policy", "baselines.base:Policy"], _ABSTRACT),
])
def test_bad_names_exit_2_before_anything_is_written(argv, words, tmp_path, capsys, registry):
    """A table checks every scenario, override and policy before its run.json marks --out (a
    bad name after the first scenario used to come after that scenario's results, leaving a
    folder that only --overwrite could reuse); a factory that builds no policy is bad input, and
    so is the abstract base class (it used to run, to a NotImplementedError at the first step)."""
    out = tmp_path / "out"
    assert ev.main([*argv, "--episodes", "1", "--out", str(out), "--quiet"]) == 2
    assert words in _err_line(capsys)
    assert not out.exists() or os.listdir(out) == []


@pytest.mark.parametrize("held", ["[1, 2]", "not json"])
def test_a_run_json_that_is_no_run_record_is_refused_naming_it(held, tmp_path, capsys, registry):
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.json").write_text(held)
    assert ev.main(["--scenario", "sync", "--policy", "toward", "--episodes", "1", "--out",
                    str(out), "--resume", "--quiet"]) == 2
    err = _err_line(capsys)
    assert str(out / "run.json") in err and "run record" in err
    assert (out / "run.json").read_text() == held


def test_a_damaged_series_file_stops_a_resume_naming_it(tmp_path, capsys, registry):
    registry["toward"] = TowardNeighbours
    out = tmp_path / "run"
    assert ev.main(_cli(out, episodes=2)) == 0
    capsys.readouterr()
    (out / "series" / "seed_3.npz").write_bytes(b"junk")
    assert ev.main(_cli(out, "--resume", episodes=2)) == 2
    err = _err_line(capsys)
    assert str(out / "series" / "seed_3.npz") in err and "finished seed 3" in err


def test_saved_in_holds_only_after_a_whole_save_of_this_very_result(tmp_path):
    """``EvalResult.saved_in``: what a resume that ran no episode checks before drawing again.
    True after ``save``; false when a plot is missing, when ``summary.json`` (written last) is
    another result's or torn, and before anything is saved; ``fresh`` counts the episodes run."""
    out = str(tmp_path / "run")
    res = ev.evaluate("sync", TowardNeighbours, [0, 1], overrides={"max_steps": 5}, out=out)
    assert res.fresh == 2 and not res.saved_in(out)
    written = res.save(out)
    assert res.saved_in(out) and set(res.plot_paths(out)) <= set(written)
    again = ev.evaluate("sync", TowardNeighbours, [0, 1], overrides={"max_steps": 5}, out=out,
                        resume=True)
    assert again.fresh == 0 and again.saved_in(out)
    assert not again.saved_in(out, gif=True)  # no GIF was drawn
    os.remove(res.plot_paths(out)[0])
    assert not res.saved_in(out) and not res.saved_in(out, plots=False)
    res.save(out, plots=False)  # a save without plots: a resume with them draws them again
    assert res.saved_in(out, plots=False) and not res.saved_in(out)
    res.save(out)
    other = ev.evaluate("sync", TowardNeighbours, [0], overrides={"max_steps": 5})
    assert not other.saved_in(out)  # one seed fewer: another summary
    summary = os.path.join(out, "summary.json")
    with open(summary, "r+", encoding="utf-8") as f:
        f.truncate(100)
    assert not res.saved_in(out)
    assert ev.evaluate("sync", TowardNeighbours, [0], overrides={"max_steps": 5}).fresh == 1
    # an interrupted save leaves no manifest: nothing of it is taken as whole
    res.save(out)
    from baselines import plots

    def cut(*args, **kwargs):
        raise KeyboardInterrupt

    real, plots.plot_time = plots.plot_time, cut
    try:
        with pytest.raises(KeyboardInterrupt):
            res.save(out)
    finally:
        plots.plot_time = real
    assert not res.saved_in(out) and not res.saved_in(out, plots=False)


def _files_but_run_json(root):
    return {p.relative_to(root): p.read_bytes() for p in root.rglob("*")
            if p.is_file() and p.name != "run.json"}


def test_resumes_with_and_without_plots_and_an_interrupted_one_end_as_a_straight_run(
        tmp_path, registry, monkeypatch):
    """Every file as a straight run leaves it (bytes, run.json aside): after a resume with more
    episodes and --no-plots (the 2 episodes' plots removed) then one with plots (drawn again),
    and after a resume interrupted while it drew (the next one draws them all)."""
    from baselines import plots

    straight, cut, bare = tmp_path / "straight", tmp_path / "cut", tmp_path / "bare"
    assert ev.main(_cli(straight)) == 0 and ev.main(_cli(bare, "--no-plots")) == 0
    assert ev.main(_cli(cut, episodes=2)) == 0
    assert ev.main(_cli(cut, "--resume", "--no-plots")) == 0  # no plot of 2 episodes is left
    assert _files_but_run_json(cut) == _files_but_run_json(bare)
    assert ev.main(_cli(cut, "--resume")) == 0
    assert _files_but_run_json(cut) == _files_but_run_json(straight)
    again = tmp_path / "again"
    assert ev.main(_cli(again, episodes=2)) == 0
    real, calls = plots.plot_time, []

    def second_cut(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(plots, "plot_time", second_cut)
    assert ev.main(_cli(again, "--resume")) == 130
    monkeypatch.setattr(plots, "plot_time", real)
    assert ev.main(_cli(again, "--resume")) == 0
    assert _files_but_run_json(again) == _files_but_run_json(straight)


def test_a_resume_of_a_finished_run_or_table_rewrites_none_of_its_files(tmp_path, registry):
    """The CLI's --resume with no seed left to run keeps every file as it is, ``run.json`` and
    the table's own results included (single run: plots included; table: each entry), and
    draws a missing plot again."""
    def stamps(root):
        return {p: (p.stat().st_mtime_ns, p.stat().st_ino) for p in root.rglob("*")
                if p.is_file()}

    single, table = tmp_path / "single", tmp_path / "table"
    assert ev.main(_cli(single)) == 0 and ev.main(_table_cli(table, episodes=2)) == 0
    before = {single: stamps(single), table: stamps(table)}
    texts = {p: p.read_bytes() for p in (table / "results.md", table / "results.json")}
    assert any(p.suffix == ".png" for p in before[single])
    assert ev.main(_cli(single, "--resume")) == 0
    assert ev.main(_table_cli(table, "--resume", episodes=2)) == 0
    assert stamps(single) == before[single]
    assert stamps(table) == before[table]
    assert {p: p.read_bytes() for p in texts} == texts
    plot = next(p for p in before[single] if p.suffix == ".png")
    plot.unlink()
    assert ev.main(_cli(single, "--resume")) == 0 and plot.exists()


def test_drawing_code_names_each_modules_source_and_the_libraries(tmp_path, monkeypatch):
    """:func:`baselines.output.drawing_code` changes with a drawing module's source and with
    a library's version, not otherwise; a module that is not there is named ``None``."""
    from baselines import output

    (tmp_path / "draws_x.py").write_text("A = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    first = output.drawing_code(("draws_x", "no_such_module_x"))
    assert first == output.drawing_code(("draws_x", "no_such_module_x"))
    assert first["modules"]["no_such_module_x"] is None
    assert set(first["libraries"]) == set(output.DRAWING_LIBRARIES)
    assert first["libraries"]["matplotlib"] is not None
    (tmp_path / "draws_x.py").write_text("A = 2\n")
    assert output.drawing_code(("draws_x", "no_such_module_x")) != first
    import importlib.metadata as md

    real = md.version
    monkeypatch.setattr(md, "version", lambda lib: "0.0" if lib == "matplotlib" else real(lib))
    assert output.drawing_code(("draws_x",))["libraries"]["matplotlib"] == "0.0"


def test_a_resume_after_the_drawing_code_changed_draws_the_plots_again(
        tmp_path, registry, monkeypatch):
    """A finished run's plots are kept by a resume only while the code and the libraries that
    drew them are the same: after a matplotlib upgrade (its version, as the manifest records it)
    they are drawn again, and ``summary.json`` and the episodes are kept."""
    import importlib.metadata as md

    out = tmp_path / "run"
    assert ev.main(_cli(out)) == 0
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*")
              if p.is_file() and p.name != "run.json"}  # (a resume writes run.json)
    data = {p: p.read_bytes() for p in stamps if p.suffix in (".json", ".csv", ".npz")
            and p.name != "saved.json"}
    assert ev.main(_cli(out, "--resume")) == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    real = md.version
    monkeypatch.setattr(md, "version", lambda lib: "99.0" if lib == "matplotlib" else real(lib))
    assert ev.main(_cli(out, "--resume")) == 0
    changed = {p.name for p, t in stamps.items() if p.stat().st_mtime_ns != t}
    assert {p.name for p in stamps if p.suffix == ".png"} <= changed
    assert {p: p.read_bytes() for p in data} == data  # no episode run again
    saved = json.loads((out / "saved.json").read_text())
    assert saved["drawn_by"]["libraries"]["matplotlib"] == "99.0"
    assert set(saved["drawn_by"]["modules"]) == set(ev.PLOT_CODE)
    # nothing drawn: no drawing code recorded
    bare = tmp_path / "bare"
    assert ev.main(_cli(bare, "--no-plots")) == 0
    assert json.loads((bare / "saved.json").read_text())["drawn_by"] is None


def test_a_resume_asked_for_a_gif_draws_it_and_a_missing_renderer_keeps_the_summary(
        tmp_path, registry, monkeypatch, capsys):
    """--resume --gif of a finished run without one draws it (then keeps it); without a
    renderer, the table's entries still get their summary.json and the GIF is named skipped."""
    out = tmp_path / "run"
    argv = ["--scenario", "sync", "--policy", "toward", "--episodes", "1", "--out", str(out),
            "--override", "max_steps=10", "--quiet"]
    assert ev.main(argv) == 0 and not (out / "episode.gif").exists()
    assert ev.main(argv + ["--resume", "--gif"]) == 0 and (out / "episode.gif").exists()
    stamp = (out / "episode.gif").stat().st_mtime_ns
    assert ev.main(argv + ["--resume", "--gif"]) == 0
    assert (out / "episode.gif").stat().st_mtime_ns == stamp
    monkeypatch.setitem(sys.modules, "envs.render", None)
    table = tmp_path / "table"
    assert ev.main(_table_cli(table, "--gif")) == 0
    assert "gif skipped" in capsys.readouterr().err
    assert (table / "sync" / "toward" / "summary.json").exists()


def test_a_resume_of_a_policy_loaded_from_another_source_is_refused(tmp_path):
    """``source`` (a learned policy's file digest) is part of a run's identity: the episodes of
    one file are not read back for another, and a run without it keeps its old identity."""
    out = str(tmp_path / "run")
    ev.evaluate("sync", TowardNeighbours, [0], overrides={"max_steps": 5}, out=out,
                source="policy.npz sha256 aa")
    assert json.loads((tmp_path / "run" / "run.json").read_text())["source"] == \
        "policy.npz sha256 aa"
    with pytest.raises(ev.OutputError, match="holds another run"):
        ev.evaluate("sync", TowardNeighbours, [0], overrides={"max_steps": 5}, out=out,
                    source="policy.npz sha256 bb", resume=True)
    assert ev.evaluate("sync", TowardNeighbours, [0], overrides={"max_steps": 5}, out=out,
                       source="policy.npz sha256 aa", resume=True).fresh == 0
    plain = str(tmp_path / "plain")
    ev.evaluate("sync", TowardNeighbours, [0], overrides={"max_steps": 5}, out=plain)
    assert "source" not in json.loads((tmp_path / "plain" / "run.json").read_text())


def test_a_source_that_is_not_a_string_is_refused_before_any_run(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(TypeError, match="source must be a string"):
        ev.evaluate("sync", TowardNeighbours, [0], overrides={"max_steps": 5}, out=str(out),
                    source=123)
    assert not out.exists()


class TowardAgain(TowardNeighbours):
    """Another policy of the same name (the label a run.json keeps)."""


def test_a_resume_with_another_spec_of_the_same_name_is_refused(tmp_path):
    """Two "module:attr" specs whose policies share a name are two runs: a resume must not mix
    their episodes (run.json keeps the spec and its module file's digest)."""
    kw = dict(overrides={"max_steps": 5}, out=str(tmp_path / "r"))
    first = ev.evaluate("sync", "test_evaluate:TowardNeighbours", range(2), **kw)
    assert first.policy == TowardNeighbours.name
    assert "test_evaluate:TowardNeighbours (module sha256 " in json.loads(
        (tmp_path / "r" / "run.json").read_text())["source"]
    with pytest.raises(ValueError, match="run"):
        ev.evaluate("sync", "test_evaluate:TowardAgain", range(4), resume=True, **kw)
    assert ev.evaluate("sync", "test_evaluate:TowardNeighbours", range(4), resume=True,
                       **kw).fresh == 2


def test_a_resume_refuses_episodes_csv_whose_columns_are_not_the_tools():
    """A resume appends rows in the tool's column order: a file whose header has the columns
    in another order (or others) is refused, its rows untouched."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        kw = dict(overrides={"max_steps": 5}, out=d, progress=False)
        ev.evaluate("sync", "passivity", range(2), **kw)
        path = os.path.join(d, "episodes.csv")
        lines = open(path).read().splitlines()
        head = lines[0].split(",")
        head[0], head[1] = head[1], head[0]
        swapped = "\n".join([",".join(head)] + lines[1:]) + "\n"
        open(path, "w").write(swapped)
        with pytest.raises(ev.OutputError, match="has columns"):
            ev.evaluate("sync", "passivity", range(3), resume=True, **kw)
        assert open(path).read() == swapped


def test_a_descending_range_reaching_below_zero_is_refused_before_any_episode(tmp_path):
    out = tmp_path / "r"
    with pytest.raises(ValueError, match="-1"):
        ev.evaluate("sync", "passivity", range(2, -2, -1), overrides={"max_steps": 5},
                    out=str(out), progress=False)
    assert not (out / "episodes.csv").exists() or \
        len((out / "episodes.csv").read_text().splitlines()) <= 1


def test_an_interrupt_while_a_series_is_saved_leaves_no_row_and_the_resume_runs_it(tmp_path,
                                                                                  monkeypatch):
    """A finished episode's series is written before its row, so a run stopped between the two
    leaves no row without a series: the resume runs that seed again and ends as a straight
    run."""
    kw = dict(overrides={"max_steps": 5}, progress=False)
    save = em.EpisodeSeries.save
    calls = []

    def save_then_stop(self, path):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return save(self, path)

    monkeypatch.setattr(em.EpisodeSeries, "save", save_then_stop)
    out = tmp_path / "r"
    with pytest.raises(KeyboardInterrupt):
        ev.evaluate("sync", "passivity", range(3), out=str(out), **kw)
    monkeypatch.setattr(em.EpisodeSeries, "save", save)
    rows = (out / "episodes.csv").read_text().splitlines()
    assert len(rows) == 2  # the header and seed 0's row
    resumed = ev.evaluate("sync", "passivity", range(3), out=str(out), resume=True, **kw)
    straight = ev.evaluate("sync", "passivity", range(3), out=str(tmp_path / "s"), **kw)
    assert repr(resumed.rows) == repr(straight.rows) and resumed.fresh == 2  # nan != nan


def test_a_damaged_policy_input_is_raised_not_taken_for_not_applicable():
    from training.policy import PolicyFileError

    def damaged(env):
        raise PolicyFileError("p.npz", "w0", "be finite", "nan")

    with pytest.raises(PolicyFileError, match="policy file p.npz"):
        ev.evaluate("sync", damaged, range(1), overrides={"max_steps": 5})


def test_a_table_with_workers_but_no_ray_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray: ImportError
    with pytest.raises(ImportError, match="Ray is not installed"):
        ev.results_table(["sync"], ["passivity"], episodes=1, out=str(tmp_path / "t"),
                         workers=2, progress=False, plots=False)
    assert not (tmp_path / "t").exists() or not os.listdir(tmp_path / "t")


def test_a_long_policy_name_becomes_a_component_that_can_be_written(tmp_path):
    from baselines.output import SAFE_COMPONENT_MAX, safe_component

    long_a, long_b = "a" * 300, "a" * 299 + "b"
    for name in (long_a, long_b):
        assert len(safe_component(name)) <= SAFE_COMPONENT_MAX
    assert safe_component(long_a) != safe_component(long_b)
    assert safe_component("a" * SAFE_COMPONENT_MAX) == "a" * SAFE_COMPONENT_MAX

    class Long(TowardNeighbours):
        name = "x" * 300

    ev.results_table(["sync"], [Long], episodes=1, overrides={"max_steps": 5},
                     out=str(tmp_path / "t"), plots=False, progress=False)
    assert (tmp_path / "t" / "sync" / safe_component("x" * 300) / "summary.json").exists()


def test_a_damaged_row_or_truncated_series_stops_a_resume_naming_the_file(tmp_path, registry):
    kw = dict(overrides={"max_steps": 5}, out=str(tmp_path / "r"))
    ev.evaluate("sync", "toward", range(2), **kw)
    csv_path = tmp_path / "r" / "episodes.csv"
    good = csv_path.read_text()
    lines = good.splitlines()
    csv_path.write_text("\n".join(lines[:-1] + [lines[-1].rsplit(",", 1)[0]]) + "\n")
    with pytest.raises(ev.OutputError, match="episodes.csv.*unreadable row"):
        ev.evaluate("sync", "toward", range(3), resume=True, **kw)
    csv_path.write_text(good)
    series = tmp_path / "r" / "series" / "seed_1.npz"
    series.write_bytes(series.read_bytes()[:50])
    with pytest.raises(ev.OutputError, match="seed_1.npz.*cannot be read"):
        ev.evaluate("sync", "toward", range(3), resume=True, **kw)
    series.unlink()  # missing: the message's remedy, deleting the seed's row, runs it again
    with pytest.raises(ev.OutputError, match="seed_1.npz' is missing .*delete its row from "
                                             "episodes.csv to run it again"):
        ev.evaluate("sync", "toward", range(3), resume=True, **kw)
    csv_path.write_text("\n".join(good.splitlines()[:-1]) + "\n")  # the header, seed 0's row
    result = ev.evaluate("sync", "toward", range(3), resume=True, **kw)
    assert [r["seed"] for r in result.rows] == [0, 1, 2] and series.exists()


def test_a_run_into_a_directory_another_process_holds_is_refused_and_its_lock_ends_with_it(
        tmp_path, capsys):
    """An output directory is locked (flock) while a run writes into it: another process's
    run is refused with nothing written (evaluate, and train before any work), and the lock is
    released when the run returns."""
    from baselines.output import _LOCKED
    from training.train import main as train_main

    out = tmp_path / "busy"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, os, sys, time\n"
         "fd = os.open(sys.argv[1], os.O_RDONLY)\nfcntl.flock(fd, fcntl.LOCK_EX)\n"
         "print('held', flush=True)\ntime.sleep(120)\n", str(out)],
        stdout=subprocess.PIPE, text=True)
    args = ["--scenario", "sync", "--policy", "passivity", "--episodes", "1", "--out", str(out),
            "--override", "max_steps=5", "--quiet", "--no-plots"]
    try:
        assert holder.stdout.readline().strip() == "held"
        assert ev.main(args) == 2
        assert "is in use by another run" in capsys.readouterr().err
        assert train_main(["--scenario", "sync", "--out", str(out), "--timesteps", "64",
                           "--no-progress"]) == 2
        assert "is in use by another run" in capsys.readouterr().err
        assert os.listdir(out) == []
    finally:
        holder.kill()
        holder.wait()
    held = []
    save = ev.EvalResult.save

    def save_checking_the_lock(self, path, **kwargs):
        held.append(os.path.realpath(path) in _LOCKED)  # still held from the run before it
        return save(self, path, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ev.EvalResult, "save", save_checking_the_lock)
        assert ev.main(args) == 0 and (out / "episodes.csv").exists()
    assert held == [True]
    assert os.path.realpath(out) not in _LOCKED  # released when the run returned
    assert ev.main(args[:-2] + ["--resume", "--quiet", "--no-plots"]) == 0  # this process again


def _hold_lock(path):
    from lock_holder import hold_lock

    return hold_lock(path)


def test_an_overwrite_of_a_folder_above_another_run_is_refused_with_nothing_deleted(
        tmp_path, capsys):
    """--overwrite of a results folder deleted the files of a run another process was writing
    in one of its subfolders (a review lost 13 of 80 series that way): every folder it would
    delete into is locked first, and one another run holds refuses the whole clear."""
    from baselines.output import _LOCKED, releases_out_locks

    from baselines.output import OutputError, prepare_out_dir

    out = tmp_path / "table"
    kw = dict(episodes=2, overrides={"max_steps": 5}, out=str(out), plots=False, progress=False)
    ev.results_table(["sync"], ["passivity"], **kw)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    assert (out / "sync" / "passivity" / "episodes.csv") in [out / p for p in before]
    holder = _hold_lock(out / "sync" / "passivity")
    try:
        with pytest.raises(OutputError, match="passivity' is in use by another run"):
            ev.results_table(["sync"], ["passivity"], overwrite=True, **kw)
        # the generic clear of prepare_out_dir, which training.train's --overwrite uses
        with pytest.raises(OutputError, match="passivity' is in use by another run"):
            releases_out_locks(prepare_out_dir)(str(out), overwrite=True, patterns=("*",),
                                                depth=3)
        assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
        assert not any(k.startswith(os.path.realpath(out)) for k in _LOCKED)
    finally:
        holder.kill()
        holder.wait()
    ev.results_table(["sync"], ["passivity"], overwrite=True, **kw)  # free again: it goes


def test_a_run_inside_a_folder_another_run_holds_is_refused_and_beside_one_is_not(tmp_path,
                                                                                   capsys):
    """A run's tree is its own: a run into a subfolder of a folder another process holds is
    refused, naming that folder (its --overwrite could delete the new run's files); a run into
    a sibling of a held folder goes on. A folder this process removed while clearing is no
    longer counted as locked (a folder made again there is another, unlocked one)."""
    from baselines.output import _LOCKED, prepare_out_dir, releases_out_locks

    top = tmp_path / "results"
    (top / "held").mkdir(parents=True)

    def args(into):
        return ["--scenario", "sync", "--policy", "passivity", "--episodes", "1", "--out",
                str(into), "--override", "max_steps=5", "--quiet", "--no-plots"]

    holder = _hold_lock(top)
    try:
        assert ev.main(args(top / "sync" / "run")) == 2
        err = capsys.readouterr().err
        assert "is inside" in err and repr(str(top)) in err and "in use by another run" in err
        assert not (top / "sync").exists()  # refused before its folders were made
    finally:
        holder.kill()
        holder.wait()
    holder = _hold_lock(top / "held")
    try:
        assert ev.main(args(top / "beside")) == 0
    finally:
        holder.kill()
        holder.wait()
    (top / "gone" / "deep").mkdir(parents=True)
    (top / "gone" / "deep" / "x.csv").write_text("1\n")

    @releases_out_locks
    def clear_then_check():
        prepare_out_dir(str(top / "gone"), overwrite=True, patterns=("*.csv",), depth=1)
        assert not (top / "gone" / "deep").exists()
        assert os.path.realpath(top / "gone" / "deep") not in _LOCKED

    clear_then_check()


def test_a_run_into_a_directory_another_thread_holds_is_refused_and_a_finished_ones_is_not(
        tmp_path, capsys):
    """flock tells processes apart, not threads: a run from a second thread of this process into
    a directory the first is writing is refused with nothing written; once the first has ended,
    the directory is free again."""
    import threading

    from baselines.output import _LOCKED, lock_out_dir, releases_out_locks

    out = tmp_path / "busy"
    out.mkdir()
    took, finish = threading.Event(), threading.Event()

    @releases_out_locks
    def hold():
        lock_out_dir(str(out))
        took.set()
        finish.wait(60)

    holder = threading.Thread(target=hold)
    holder.start()
    def args(into):
        return ["--scenario", "sync", "--policy", "passivity", "--episodes", "1", "--out",
                str(into), "--override", "max_steps=5", "--quiet", "--no-plots"]

    try:
        assert took.wait(60)
        assert ev.main(args(out)) == 2
        assert "in use by another run in this process" in capsys.readouterr().err
        assert os.listdir(out) == []
    finally:
        finish.set()
        holder.join()
    assert os.path.realpath(out) not in _LOCKED  # released when hold() returned
    assert ev.main(args(out)) == 0 and (out / "episodes.csv").exists()

    # a thread that took a lock outside any releasing call and ended: its lock is taken over,
    # and released when the run that took it over returns, so a later thread's run may go
    stale = tmp_path / "stale"
    stale.mkdir()
    t = threading.Thread(target=lock_out_dir, args=(str(stale),))
    t.start()
    t.join()
    assert os.path.realpath(stale) in _LOCKED
    assert ev.main(args(stale)) == 0
    assert os.path.realpath(stale) not in _LOCKED
    codes = []
    later = threading.Thread(target=lambda: codes.append(ev.main(args(stale) + ["--overwrite"])))
    later.start()
    later.join()
    assert codes == [0]


def test_a_sparse_weight_matrix_override_is_evaluated_and_recorded_as_the_dense_one():
    """make_config takes a scipy sparse weight matrix; the harness's records write it as the
    dense one (it raised TypeError: csr_matrix is not JSON serializable)."""
    import scipy.sparse as sp

    from baselines.report import jsonable

    ring = np.roll(np.eye(4), 1, 1) + np.roll(np.eye(4), -1, 1)
    assert jsonable({"graph": sp.csr_matrix(ring)}) == jsonable({"graph": ring})
    runs = [ev.evaluate("sync", "passivity", [0], overrides={"graph": g, "max_steps": 5})
            for g in (sp.csr_matrix(ring), ring)]
    assert jsonable(runs[0].rows) == jsonable(runs[1].rows)  # (NaN as None)
    assert runs[0].identity() == runs[1].identity()
