"""The Gymnasium environment: Gymnasium's own checker, determinism, the MPC as a policy
scoring exactly what ``tubeherd run`` did, the random policy's floor, vector
environments, the stage options, the scene sources and the reward's parts."""

from __future__ import annotations

import subprocess
import sys
import warnings
from importlib.metadata import entry_points

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tubeherd.envs as te
from tubeherd.cli import main
from tubeherd.runner import read_log
from tubeherd.scenario import (
    apply_overrides,
    load_scenario,
    parse_scenario,
    read_yaml,
    resolve_scenario,
)

ID = "tubeherd.envs:tubeherd/TubeHerd-v0"


@pytest.fixture(scope="module")
def env():
    e = gym.make(ID, scenario="demo")
    yield e
    e.close()


def _run(tmp_path, *args):
    """``tubeherd run`` into tmp_path; its log's records and return under the reward."""
    code = main(["run", *args, "--out", str(tmp_path), "--no-figures", "--quiet"])
    header, steps, end = read_log(tmp_path / "run.jsonl")
    return code, steps, end["summary"], te.log_return(tmp_path / "run.jsonl")


def test_gymnasiums_checker_passes_without_a_warning():
    e = gym.make(ID, scenario="demo", render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(e.unwrapped)  # reset/step determinism, spaces, rendering, close
    assert [str(w.message) for w in caught] == []
    frame = e.unwrapped.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    e.close()


def test_the_id_is_registered_and_declared_as_an_entry_point():
    assert gym.spec("tubeherd/TubeHerd-v0").entry_point == "tubeherd.envs.env:TubeHerdEnv"
    (ep,) = [e for e in entry_points(group="gymnasium.envs") if e.name == "tubeherd"]
    assert ep.value == "tubeherd.envs:register_envs"
    # A fresh interpreter finds the id through the module prefix alone.
    code = (
        "import gymnasium as gym; e = gym.make('tubeherd.envs:tubeherd/TubeHerd-v0'); "
        "o, i = e.reset(seed=0); print(sorted(o), i['scenario'])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "'robots'" in out.stdout and out.stdout.strip().endswith("demo")


def test_the_spaces_are_the_documented_ones(env):
    o = env.observation_space
    shapes = {k: o[k].shape for k in o}
    assert shapes == {
        "robots": (2, 3),
        "markers": (3, 2),
        "markers_visible": (3,),
        "object_circle": (3,),
        "object_outline": (16, 2),
        "obstacles": (4, 8, 2),
        "obstacles_present": (4,),
        "receptacle": (4,),
        "stage": (),
        "time": (1,),
    }
    assert o["stage"].n == 2
    np.testing.assert_array_equal(env.action_space.high, [0.15, 0.4, 0.15, 0.4])
    np.testing.assert_array_equal(env.action_space.low, -env.action_space.high)
    obs, info = env.reset(seed=0)
    assert obs["obstacles_present"].tolist() == [1, 0, 0, 0]  # the demo has one box
    assert obs["stage"] == 0 and info["stage"] == "envelop" and info["t"] == 0.0
    sc = load_scenario("demo")
    np.testing.assert_allclose(obs["receptacle"], [0.025, 0.525, 0.275, 0.775], atol=1e-7)
    assert np.hypot(*(obs["object_circle"][:2] - sc.objects[0].pose[:2])) < 0.03


def test_seeded_resets_give_identical_episodes(env):
    def episode(seed):
        policy = te.RandomPolicy(env.action_space, seed=7)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(40):
            obs, r, term, trunc, info = env.step(policy(obs))
            out.append((obs, r, term, trunc, info["reward_terms"]))
            if term or trunc:
                break
        return out

    a, b, c = episode(3), episode(3), episode(4)
    assert len(a) == len(b) > 10
    for x, y in zip(a, b, strict=True):
        assert gym.utils.env_checker.data_equivalence(x, y, exact=True)
    assert not np.array_equal(a[0]["robots"], c[0]["robots"])  # the seed is the start jitter


def test_a_reset_gives_the_robots_their_own_labels_again(env):
    """A tube folded in one episode swapped the robots' labels; the next starts unswapped."""
    env.reset(seed=0)
    ctrls = env.unwrapped._ctrls
    ctrls[0].labels.swapped = True
    env.reset(seed=0)
    assert [c.labels.swapped for c in env.unwrapped._ctrls] == [False, False]
    assert env.unwrapped._ctrls[0].labels is env.unwrapped._ctrls[1].labels


def test_the_mpc_policy_scores_what_tubeherd_run_did(env, tmp_path):
    code, steps, summary, logged = _run(tmp_path, "demo", "--seed", "1")
    assert code == 0 and summary["outcome"] == "delivered"
    for _ in range(2):  # the second episode reuses the controllers: still the same run
        ep = te.rollout(env, te.MPCPolicy(env), seed=1)
        assert ep.outcome == summary["outcome"]
        assert ep.steps == logged["steps"] == len(steps) - 1
        assert ep.t == summary["times"]["total_s"]
        np.testing.assert_array_equal(ep.actions, [s["command"] for s in steps[:-1]])
        assert ep.ret == logged["return"]
        assert ep.terms == logged["terms"]
    assert ep.terms["success"] == 100.0 and ep.terms["stage_done"] == 10.0
    assert ep.ret > 100.0


def test_the_random_policy_never_delivers_the_demo(env):
    mpc = te.rollout(env, te.MPCPolicy(env), seed=0)
    for seed in range(3):
        ep = te.rollout(env, te.RandomPolicy(env.action_space, seed=seed), seed=seed)
        assert ep.outcome in ("collision", "timeout")
        assert ep.terms["success"] == 0.0
        assert ep.ret < mpc.ret - 100.0


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_vector_environments_run_the_same_episodes(mode):
    single = te.TubeHerdEnv("demo")
    expected = []
    for seed in (0, 1):
        single.reset(seed=seed)
        for _ in range(6):
            obs, r, *_ = single.step(single.mpc_action())
        expected.append((obs["robots"], r))
    single.close()
    vec = gym.make_vec(ID, num_envs=2, vectorization_mode=mode, scenario="demo")
    try:
        vec.reset(seed=[0, 1])
        for _ in range(6):
            obs, r, term, trunc, info = vec.step(np.stack(vec.call("mpc_action")))
        assert not term.any() and not trunc.any()
        for i, (robots, reward) in enumerate(expected):
            np.testing.assert_array_equal(obs["robots"][i], robots)
            assert r[i] == reward
    finally:
        vec.close()


def test_the_stage_options(tmp_path):
    code, steps, summary, logged = _run(tmp_path / "env", "demo", "--until", "envelop")
    e = gym.make(ID, scenario="demo", stage="envelop")
    assert e.observation_space["stage"].n == 1
    ep = te.rollout(e, te.MPCPolicy(e), seed=0)
    assert ep.outcome == summary["outcome"] == "enveloped"
    assert ep.ret == logged["return"] and ep.terms["success"] == 100.0
    e.close()
    # Transport alone starts where the MPC's enveloping ends and ends as the mission does.
    full = te.rollout(t := gym.make(ID, scenario="demo", stage="mission"), te.MPCPolicy(t), seed=0)
    e = gym.make(ID, scenario="demo", stage="transport")
    obs, info = e.reset(seed=0)
    assert info["stage"] == "transport" and obs["stage"] == 1
    assert info["t"] == pytest.approx(summary["times"]["envelop_done_s"])
    ep = te.rollout(e, te.MPCPolicy(e), seed=0)
    assert ep.outcome == "delivered" and ep.t == full.t
    assert ep.steps == full.steps - len(steps) + 1
    e.close()
    with pytest.raises(ValueError, match="stage must be one of"):
        te.TubeHerdEnv("demo", stage="fly")


def test_scenes_from_a_list_a_generator_and_the_reset_options():
    fig8a = load_scenario("paper/fig8a")
    e = te.TubeHerdEnv(["demo", fig8a])
    names = [e.reset(seed=s)[1]["scenario"] for s in range(8)]
    assert set(names) == {"demo", "fig8a"}
    assert names == [e.reset(seed=s)[1]["scenario"] for s in range(8)]  # drawn by the seed
    assert e.reset(seed=0, options={"scenario": "paper/fig8b"})[1]["scenario"] == "fig8b"
    e.close()
    demo = load_scenario("demo")
    placed = te.ObjectPlacement(demo, region=(0.7, 0.3, 1.1, 0.5))
    e = te.TubeHerdEnv(placed)
    centres = {tuple(e.reset(seed=s)[0]["object_circle"][:2].round(3)) for s in range(4)}
    assert len(centres) == 4
    assert all(0.65 < x < 1.15 and 0.25 < y < 0.55 for x, y in centres)
    e.close()
    with pytest.raises(te.scenes.ScenarioError, match="empty"):
        te.TubeHerdEnv([])


def _demo_with(*overrides):
    return parse_scenario(apply_overrides(read_yaml(resolve_scenario("demo")), overrides))


def test_an_episode_ends_as_a_run_does_and_pays_its_terms():
    # Truncated at the first period past the time limit (the 10th), not terminated.
    e = te.TubeHerdEnv(_demo_with("simulation.time_limit=1.4"))
    e.reset(seed=0)
    for k in range(10):
        obs, r, term, trunc, info = e.step(np.zeros(4))
        assert (term, trunc) == (False, k == 9)
    assert info["outcome"] == "timeout" and info["reward_terms"]["collision"] == 0.0
    with pytest.raises(RuntimeError, match="reset"):
        e.step(np.zeros(4))
    # Driving straight into the bottom wall ends in a collision, with its penalty.
    e.reset(seed=0)
    for _ in range(200):
        obs, r, term, trunc, info = e.step(np.array([-0.15, 0.0, -0.15, 0.0]))
        if term or trunc:
            break
    assert term and not trunc and info["outcome"] == "collision"
    assert info["reward_terms"]["collision"] == -100.0
    # The progress terms add up to the change of the potential.
    w = te.RewardWeights()
    reward = te.Reward(e.scenario, e.stages, w)
    ep = te.rollout(e, te.MPCPolicy(e), seed=0)
    phi_end = reward.potential(e.observation, e.stage)
    e.reset(seed=0)
    phi0 = reward.potential(e.observation, e.stage)
    assert ep.outcome == "timeout" and phi_end > phi0 + 0.05
    assert ep.terms["progress"] == pytest.approx(w.progress * (phi_end - phi0), rel=1e-9)
    # Weights are settings: a zero progress weight leaves only the penalties.
    quiet = te.TubeHerdEnv("demo", reward=te.RewardWeights(progress=0.0, effort=0.0))
    ep = te.rollout(quiet, lambda o: np.zeros(4), seed=0, max_steps=5)
    assert ep.ret == 0.0 and ep.steps == 5
    quiet.close()
    e.close()


def test_without_gymnasium_the_import_says_what_to_install():
    code = "import sys; sys.modules['gymnasium'] = None; import tubeherd.envs"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "pip install 'tubeherd[gym]'" in out.stderr.strip().splitlines()[-1]


def test_bench_gym_reports_its_figures():
    """The benchmark's figures, on a tiny budget (no timing asserted)."""
    from tubeherd.bench.gym import bench_gym

    r = bench_gym(runs=1, seconds=0.6, quiet=True, export_run_s=1.5)
    assert r["steps_per_run"] == 4
    assert r["env_real_time_factor"] > 0 and r["world_real_time_factor"] > 0
    assert set(r["vector_scaling"]) == {"sync", "async"}
    assert 1.5 <= r["mcap_run_s"] <= 1.65 + 1e-9 and r["mcap_messages"] > 50
    lv = r["live_view"]
    assert lv["viewer"] and lv["runs"] == 1 and lv["messages_received"][0] > 300
