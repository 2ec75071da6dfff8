"""Learning-quality checks (minutes): a cooperative one-step game and Gymnasium Pendulum-v1.

Run with ``pytest -m slow tests/test_agents_learning_slow.py``. The loops here are tiny and
local on purpose (the real train loop lives in uavsearch.train). One core: the coop game takes
~1 min per learner; Pendulum ~4 min per seed for td3/ddpg and ~10 min per seed for sd3 (K = 50
samples on 400-300 critics). One Pendulum run: ``python tests/test_agents_learning_slow.py td3 0``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uavsearch.agents import EnvSpec, LearnerConfig, make_learner

pytestmark = pytest.mark.slow


# ---------------------------------------------------------------- cooperative one-step game
class CoopGame:
    """N agents observe x ~ U[-1, 1]^2 and act a_k in [-1, 1]^2; every agent gets the team reward

    r(x, a) = -sum_k ||a_k - G_k x||^2 - coupling * ||a_0 - a_1||^2   (one step, done = 1).

    The optimum: a_k* = G_k x for k >= 2; for agents 0 and 1 the coupled pair
    a_0* + a_1* = g_0 + g_1, a_0* - a_1* = (g_0 - g_1) / (1 + 2 coupling).
    """

    def __init__(self, n_agents: int = 3, coupling: float = 0.5, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.n, self.coupling = n_agents, coupling
        self.gains = rng.uniform(-0.35, 0.35, size=(n_agents, 2, 2))  # |G_k x| <= 0.7
        self.spec = EnvSpec(n_agents=n_agents, obs_dim=2, state_dim=2, action_dim=2)

    def targets(self, x: np.ndarray) -> np.ndarray:
        return np.einsum("kij,bj->bki", self.gains, x)  # [B, N, 2]

    def reward(self, x: np.ndarray, a: np.ndarray) -> np.ndarray:
        r = -((a - self.targets(x)) ** 2).sum(axis=(1, 2))
        return r - self.coupling * ((a[:, 0] - a[:, 1]) ** 2).sum(axis=1)  # [B]

    def optimum(self, x: np.ndarray) -> np.ndarray:
        g = self.targets(x)
        a = g.copy()
        mean, half_diff = (
            (g[:, 0] + g[:, 1]) / 2,
            (g[:, 0] - g[:, 1]) / (2 * (1 + 2 * self.coupling)),
        )
        a[:, 0], a[:, 1] = mean + half_diff, mean - half_diff
        return a

    def observe(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.repeat(x[:, None, :], self.n, axis=1).astype(np.float32), x.astype(np.float32)


def test_coop_game_optimum_is_the_optimum():
    game, rng = CoopGame(), np.random.default_rng(1)
    x = rng.uniform(-1, 1, size=(256, 2))
    best = game.reward(x, game.optimum(x))
    for _ in range(20):
        perturbed = np.clip(game.optimum(x) + 0.05 * rng.normal(size=(256, 3, 2)), -1, 1)
        assert np.all(game.reward(x, perturbed) <= best + 1e-12)


@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint"])
def test_multi_agent_learners_reach_the_coop_optimum(algorithm):
    torch.set_num_threads(1)
    game, rng = CoopGame(), np.random.default_rng(2)
    cfg = LearnerConfig.from_scale(
        "quick",
        hidden_sizes=(64, 64),
        batch_size=64,
        warmup_steps=500,
        buffer_size=10_000,
        update_every=1,
    )
    learner = make_learner(algorithm, game.spec, cfg, seed=0)
    envs = 4  # parallel one-step episodes per env step
    for _ in range(4_000):
        x = rng.uniform(-1, 1, size=(envs, 2))
        obs, state = game.observe(x)
        a = learner.act(obs, state, explore=True)
        r = np.repeat(game.reward(x, a)[:, None], game.n, axis=1)
        next_obs, next_state = game.observe(rng.uniform(-1, 1, size=(envs, 2)))
        learner.store(obs, state, a, r, next_obs, next_state, np.ones(envs, dtype=bool))
        learner.update()
    x = rng.uniform(-1, 1, size=(1_000, 2))
    obs, state = game.observe(x)
    a = learner.act(obs, state, explore=False)
    regret = float(np.mean(game.reward(x, game.optimum(x)) - game.reward(x, a)))
    random_regret = float(
        np.mean(game.reward(x, game.optimum(x)) - game.reward(x, rng.uniform(-1, 1, a.shape)))
    )
    assert random_regret > 2.0  # the game is not trivial
    action_error = float(np.abs(a - game.optimum(x)).mean())
    msg = f"{algorithm}: regret {regret:.4f} (random {random_regret:.2f}), |a - a*| {action_error:.3f}"
    print(msg)
    assert regret < 0.03 and action_error < 0.05, msg


# ---------------------------------------------------------------- Pendulum-v1 (algorithms.md e)
# paper-era TD3 / official SD3 settings (a.2, b): 400-300, lr 1e-3, batch 100, 1e4 uniform warm-up,
# N(0, 0.1 max_action) exploration, target noise 0.2 / clip 0.5 (proxy units), SD3 K = 50.
PENDULUM = dict(
    hidden_sizes=(400, 300),
    actor_lr=1e-3,
    critic_lr=1e-3,
    batch_size=100,
    buffer_size=20_000,
    warmup_steps=10_000,
    gamma=0.99,
    tau=0.005,
    exploration_noise=0.1,
    target_noise=0.2,
    target_noise_clip=0.5,
    softmax_beta=0.5,  # lockwo/replicating_sd3 Pendulum setting
    softmax_samples=50,
    policy_delay=2,
    update_every=1,  # one update per env step (official); the quick preset uses 2
)


def pendulum_final_return(
    algorithm: str, seed: int, steps: int = 20_000, eval_episodes: int = 10
) -> float:
    """Train ``steps`` env steps with one update per step; mean deterministic eval return."""
    gym = pytest.importorskip("gymnasium")
    torch.set_num_threads(1)
    env, eval_env = gym.make("Pendulum-v1"), gym.make("Pendulum-v1")
    max_action = float(env.action_space.high[0])  # 2.0: the loop rescales the [-1, 1] proxy
    learner = make_learner(algorithm, EnvSpec(1, 3, 3, 1), LearnerConfig(**PENDULUM), seed=seed)
    raw, _ = env.reset(seed=seed)
    for _ in range(steps):
        obs = np.asarray(raw, dtype=np.float32)[None]
        action = learner.act(obs[:, None], obs, explore=True)
        raw, reward, terminated, truncated, _ = env.step(max_action * action[0, 0])
        nxt = np.asarray(raw, dtype=np.float32)[None]
        # time-limit truncation is not a terminal (a.2): done = terminated only
        learner.store(
            obs[:, None],
            obs,
            action,
            np.array([[reward]]),
            nxt[:, None],
            nxt,
            np.array([terminated]),
        )
        learner.update()
        if terminated or truncated:
            raw, _ = env.reset()
    returns = []
    for i in range(eval_episodes):
        raw, _ = eval_env.reset(seed=seed + 100 + i)
        total, done = 0.0, False
        while not done:
            obs = np.asarray(raw, dtype=np.float32)[None]
            action = learner.act(obs[:, None], obs, explore=False)
            raw, reward, terminated, truncated, _ = eval_env.step(max_action * action[0, 0])
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


@pytest.mark.parametrize("algorithm", ["td3", "ddpg", "sd3"])
def test_single_agent_learners_solve_pendulum(algorithm):
    finals = [pendulum_final_return(algorithm, seed) for seed in (0, 1, 2)]
    assert np.mean(finals) >= -250.0, f"{algorithm}: final eval returns {finals}"


if __name__ == "__main__":  # one run, e.g. `python tests/test_agents_learning_slow.py td3 0`
    import sys
    import time

    start = time.perf_counter()
    algo, seed = sys.argv[1], int(sys.argv[2])
    print(
        f"{algo} seed {seed}: final eval return {pendulum_final_return(algo, seed):.1f} "
        f"({time.perf_counter() - start:.0f} s)"
    )
