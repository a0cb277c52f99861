"""``tubeherd/TubeHerd-v0``: the mission as a Gymnasium environment.

An episode is a mission of :func:`tubeherd.run_mission` with the agent's actions in place
of the MPC's commands, built from the same pieces: the scene's plant
(:func:`tubeherd.plants.make_plant`, with its fault wrappers), its perception, and the
supervisor walking the stage table of the MPC's stage controllers, which judge when a stage
is complete (:meth:`~tubeherd.core.StageController.done`) or lost
(:meth:`~tubeherd.core.StageController.regress`) exactly as in a run. The episode ends as a
run does (:func:`tubeherd.runner.mission_end`): ``terminated`` when the last stage is done
(delivered, or enveloped with ``stage="envelop"``) or on a collision with an obstacle or a
wall, ``truncated`` at the scenario's time limit.

:meth:`TubeHerdEnv.mpc_action` is the MPC's command for the current observation, from
those same controllers: with it as the policy an episode is the run of ``tubeherd run``
for the same scene and seed, command for command (tested).
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tubeherd.control.mpc.controller import Labels
from tubeherd.control.stages import default_stages
from tubeherd.core import (
    Command,
    GroundTruth,
    IdealPerception,
    Observation,
    Perception,
    Plant,
    Stage,
    StageController,
)
from tubeherd.envs.observation import ObservationEncoder, piece_distances
from tubeherd.envs.reward import Reward, RewardWeights
from tubeherd.envs.scenes import SceneSource, scene_source
from tubeherd.plants import make_plant
from tubeherd.plants.sim import SimulationDiverged
from tubeherd.runner import DONE, Supervisor, mission_end
from tubeherd.scenario import Scenario

__all__ = ["STAGE_TABLES", "TubeHerdEnv"]

#: ``stage=`` of the environment: the stage table the supervisor walks, and the stage
#: an episode starts in.
STAGE_TABLES = {
    "mission": ((Stage.ENVELOP, Stage.TRANSPORT), Stage.ENVELOP),
    "envelop": ((Stage.ENVELOP,), Stage.ENVELOP),
    "transport": ((Stage.ENVELOP, Stage.TRANSPORT), Stage.TRANSPORT),
}


def _controller_key(sc: Scenario) -> str:
    """What the stage controllers are built from: scenes equal in it share them."""
    return json.dumps(
        {
            "controller": sc.controller.model_dump(mode="json"),
            "robots": [sc.robots.radius, sc.robots.v_max, sc.robots.w_max],
            "arena": sc.arena.model_dump(mode="json"),
            "markers": sc.tube.markers,
            "period": sc.simulation.control_period,
            "delivered_when": sc.simulation.delivered_when,
        },
        sort_keys=True,
    )


class TubeHerdEnv(gym.Env[dict[str, np.ndarray], np.ndarray]):
    """Two robots and a tube envelop an object and drag it into a receptacle.

    Parameters
    ----------
    scenario : str, Path, Scenario, list or callable
        The scenes (:func:`tubeherd.envs.scenes.scene_source`): a file or shipped name
        (default ``"demo"``), a list (one drawn per episode) or ``f(rng) -> Scenario``.
        The first scene fixes the spaces: later ones need the same number of markers and
        an arena within the first's.
    stage : {"mission", "envelop", "transport"}
        The whole mission (default), the enveloping alone, or the transport alone: the
        reset then runs the MPC's enveloping to completion, and the episode starts there.
    reward : RewardWeights, optional
        The weights of the reward (:mod:`tubeherd.envs.reward`).
    render_mode : {"rgb_array"}, optional
        A top view of the arena (matplotlib), as an (H, W, 3) uint8 array.
    outline_points, obstacle_slots, obstacle_points : int
        Sizes of the observation (:mod:`tubeherd.envs.observation`).
    plant : callable, optional
        ``plant(scenario) -> Plant`` (default :func:`tubeherd.plants.make_plant`).
    perception : callable, optional
        ``perception(scenario) -> Perception`` (default: the plant gives observations).

    Notes
    -----
    Action: ``Box(-limits, limits, (4,), float64)``, the velocities ``[v1, w1, v2, w2]``
    (m/s, rad/s) within the robots' limits (7b); values outside are clipped and a
    non-finite action is a stop. ``gymnasium.wrappers.RescaleAction`` gives [-1, 1].

    ``info`` holds ``t`` (s), ``stage``, ``outcome`` and ``reason`` (empty while the
    episode goes on), ``seed`` (the plant's), ``scenario`` (its name) and, after a
    step, ``reward_terms``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(
        self,
        scenario: Any = "demo",
        stage: str = "mission",
        *,
        reward: RewardWeights | None = None,
        render_mode: str | None = None,
        outline_points: int = 16,
        obstacle_slots: int = 4,
        obstacle_points: int = 8,
        plant: Callable[[Scenario], Plant[Any]] | None = None,
        perception: Callable[[Scenario], Perception[Any]] | None = None,
    ) -> None:
        if stage not in STAGE_TABLES:
            raise ValueError(f"stage must be one of {', '.join(STAGE_TABLES)}, got {stage!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.stage_option = stage
        self.stages, self._start_stage = STAGE_TABLES[stage]
        self._weights = reward or RewardWeights()
        self._source: SceneSource = scene_source(scenario)
        self._make_plant = plant or make_plant
        self._make_perception = perception or (lambda sc: IdealPerception())
        first = self._source(np.random.default_rng(0))
        self.encoder = ObservationEncoder(
            first.arena.rect,
            first.tube.markers,
            self.stages,
            outline_points=outline_points,
            obstacle_slots=obstacle_slots,
            obstacle_points=obstacle_points,
        )
        self.observation_space = self.encoder.space
        b = first.robots.limits.bounds
        self.action_space = spaces.Box(-b, b, dtype=np.float64)
        self._limits = first.robots.limits
        self._controllers: OrderedDict[str, list[StageController]] = OrderedDict()
        self.scenario: Scenario | None = None
        self._plant: Plant[Any] | None = None
        self._obs: Observation | None = None
        self._ended = ""

    # --------------------------------------------------------------- scenes

    def _stage_controllers(self, sc: Scenario) -> list[StageController]:
        """The MPC's stage controllers of ``sc`` (kept for the last four settings)."""
        key = _controller_key(sc)
        if key not in self._controllers:
            self._controllers[key] = default_stages(
                sc, None if Stage.TRANSPORT in self.stages else Stage.ENVELOP
            )
            while len(self._controllers) > 4:
                self._controllers.popitem(last=False)
        self._controllers.move_to_end(key)
        return self._controllers[key]

    def _load(self, sc: Scenario) -> None:
        if self.scenario is not None and sc == self.scenario:
            return
        if sc.tube.markers != self.encoder.m:
            raise ValueError(
                f"scene {sc.name} has {sc.tube.markers} markers, the environment's spaces "
                f"{self.encoder.m}"
            )
        if not np.array_equal(sc.robots.limits.bounds, self._limits.bounds):
            raise ValueError(f"scene {sc.name} has other robot limits than the action space")
        self.encoder.check_arena(sc.arena.rect)
        if self._plant is not None:
            self._plant.close()
            self._plant = None
        self._plant = self._make_plant(sc)
        self._perception = self._make_perception(sc)
        self.scenario = sc
        self._reward = Reward(sc, self.stages, self._weights)

    # -------------------------------------------------------------- episode

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """A new episode; ``seed`` seeds the plant's reset as ``tubeherd run --seed``.

        ``options``: ``{"scenario": <a scenario, file or name>}`` for this episode's scene
        instead of the source's.
        """
        super().reset(seed=seed)
        options = options or {}
        if "scenario" in options:
            sc = scene_source(options["scenario"])(self.np_random)
        else:
            sc = self._source(self.np_random)
        self._load(sc)
        plant_seed = int(self.np_random.integers(2**31 - 1)) if seed is None else int(seed)
        self._plant_seed = plant_seed
        controllers = self._stage_controllers(sc)
        for c in controllers:
            c.reset()
            if isinstance(getattr(c, "labels", None), Labels):
                c.labels.swapped = False  # a new episode: each robot under its own name
        self._ctrls = controllers
        self._by_name = {str(c.name): c for c in controllers}
        self._sup = Supervisor([c.name for c in controllers])
        self._perception.reset()
        self._obs = self._perception.perceive(self._plant.reset(plant_seed))
        self._ended = ""
        self._sup.advance(self._obs, self._by_name)
        if self._start_stage != self.stages[0]:
            self._run_mpc_until(self._start_stage)
        self._reward.reset()
        self._reward.start(self._obs, self._sup.stage)
        return self._encode(), self._info()

    def _run_mpc_until(self, stage: str) -> None:
        """Run the MPC from the episode's start until the supervisor reaches ``stage``."""
        sim = self.scenario.simulation
        while self._sup.stage != stage:
            end = mission_end(
                self._sup, self._ctrls, self._obs, self._plant.truth(), sim.time_limit
            )
            if end is not None:
                raise RuntimeError(
                    f"the MPC did not reach the {stage} stage of {self.scenario.name} "
                    f"(seed {self._plant_seed}): {end[0]}, {end[1]}"
                )
            self._obs = self._perception.perceive(self._plant.step(self.mpc_action()))
            self._sup.advance(self._obs, self._by_name)

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply ``action`` for one control period."""
        if self._obs is None or self._ended:
            raise RuntimeError("the episode has ended (or never began): call reset()")
        u = Command(np.asarray(action, dtype=float).reshape(4)).clipped(self._limits).u
        stage_before = self._sup.stage
        truth: GroundTruth | None = None
        try:
            self._obs = self._perception.perceive(self._plant.step(u))
        except SimulationDiverged as e:
            end: tuple[str, str] | None = ("simulation_diverged", str(e))
        else:
            truth = self._plant.truth()
            self._sup.advance(self._obs, self._by_name)
            end = mission_end(
                self._sup, self._ctrls, self._obs, truth, self.scenario.simulation.time_limit
            )
        outcome, reason = end or ("", "")
        pieces = self.encoder.pieces(self._obs)
        reward, parts = self._reward.step(
            stage_before,
            u,
            self._obs,
            self._sup.stage,
            None if truth is None else truth.contacts,
            outcome,
            lambda pts: piece_distances(pts, pieces),
        )
        self._ended, self._reason = outcome, reason
        truncated = outcome == "timeout"
        terminated = bool(outcome) and not truncated
        info = self._info()
        info["reward_terms"] = parts
        return self._encode(), float(reward), terminated, truncated, info

    def mpc_action(self) -> np.ndarray:
        """The MPC's command for the current observation (the stage's controller steps:
        call it once per step, then step with it). A stop once the episode has ended (a
        vector environment's autoreset ignores that action)."""
        if self._obs is None:
            raise RuntimeError("call reset() first")
        if self._ended or self._sup.stage == DONE:
            return np.zeros(4)
        return np.array(self._by_name[self._sup.stage].step(self._obs).u)

    @property
    def observation(self) -> Observation:
        """The current :class:`~tubeherd.core.Observation` (what the controllers see)."""
        if self._obs is None:
            raise RuntimeError("call reset() first")
        return self._obs

    @property
    def stage(self) -> str:
        """The supervisor's stage (DONE once the last is complete)."""
        return self._sup.stage

    def _encode(self) -> dict[str, np.ndarray]:
        stage = self._sup.stage
        index = self.stages.index(stage) if stage in self.stages else len(self.stages) - 1
        return self.encoder.encode(
            self._obs, index, self._obs.t / self.scenario.simulation.time_limit
        )

    def _info(self) -> dict[str, Any]:
        return {
            "t": float(self._obs.t),
            "stage": str(self._sup.stage),
            "outcome": self._ended,
            "reason": getattr(self, "_reason", "") if self._ended else "",
            "seed": self._plant_seed,
            "scenario": self.scenario.name,
        }

    # ------------------------------------------------------------ rendering

    def render(self) -> np.ndarray | None:
        """A top view of the current state (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array" or self._obs is None:
            return None
        from tubeherd.viz.plots import scene_image

        return scene_image(
            self._obs,
            robot_radius=self.scenario.robots.radius,
            title=f"{self.scenario.name}: {self._sup.stage}, t = {self._obs.t:.2f} s",
        )

    def close(self) -> None:
        if self._plant is not None:
            self._plant.close()
            self._plant = None
        self.scenario = None
        self._obs = None
