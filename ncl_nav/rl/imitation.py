"""A behaviour-cloning warm start for PPO: DAgger with the privileged scripted agent.

PPO from scratch stalls here: on 2 cores an hour buys ~300k steps, and a policy that
has not yet found the way around a chair pressed against by the shield learns to stand
still. So training can begin from imitation (Ross et al. 2011, DAgger): the scripted agent
(``ncl_nav.nav.agents.ScriptedAgent``: A* on the *full* occupancy grid, pure pursuit) labels
the states, and the student sees only its observation (mask, scan, goal, waypoint,
velocity) — it must learn to see and avoid what the map does not know.

Round 0 drives with the expert; each DAgger round drives with the student (the expert
takes over with probability ``beta``) and labels what the student visited. The student is
the SB3 ``MultiInputActorCriticPolicy`` PPO then fine-tunes: its action mean is fitted to
the expert's action (MSE), and its value head to the discounted return-to-go in the
reward scale ``VecNormalize`` will use, so PPO's first updates do not wreck the actor with
a random critic. The observation and return statistics go to ``VecNormalize`` as well.
"""

from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch

from ncl_nav import MAX_EPISODE_STEPS
from ncl_nav.rl.config import ImitationConfig
from ncl_nav.rl.policy import VECTOR_KEYS, normalise


def _rollout(job: tuple) -> list[dict]:
    """Episodes of one worker: observations, expert labels, rewards (runs in a subprocess)."""
    import gymnasium as gym

    import ncl_nav  # noqa: F401
    from ncl_nav.nav.agents import ScriptedAgent

    env_kwargs, seeds, state, rms, beta, max_steps = job
    torch.set_num_threads(1)
    env = gym.make("NCLIndoorNav-v0", max_episode_steps=max_steps, **env_kwargs)
    student = None
    if state is not None:  # rebuilt here: the SB3 extractor class is not picklable
        from ncl_nav.rl.policy import make_policy

        student = make_policy(env.observation_space, env.action_space)
        student.load_state_dict(state)
        student.set_training_mode(False)
    expert = ScriptedAgent(env)
    rng = np.random.default_rng(seeds[0] if seeds else 0)
    episodes = []
    try:
        for s in seeds:
            obs, _ = env.reset(seed=int(s))
            expert.reset()
            ep = {k: [] for k in obs}
            ep.update(action=[], reward=[], success=False)
            done = False
            while not done:
                label = expert.act(obs)
                act = label
                if student is not None and rng.random() >= beta:
                    with torch.no_grad():
                        o = student.obs_to_tensor(normalise(obs, rms))[0]
                        act = student.get_distribution(o).distribution.mean[0].numpy()
                for k, v in obs.items():
                    ep[k].append(v)
                ep["action"].append(label)
                obs, reward, term, trunc, info = env.step(np.clip(act, -1, 1))
                ep["reward"].append(reward)
                done = term or trunc
            ep["success"] = bool(info["is_success"])
            episodes.append(ep)
    finally:
        env.close()
    return episodes


def collect(
    env_kwargs: dict,
    seeds: list[int],
    student=None,
    rms=None,
    beta: float = 1.0,
    max_steps: int = MAX_EPISODE_STEPS,
    workers: int = 2,
) -> list[dict]:
    """Episodes with seeds ``seeds`` split across ``workers`` processes."""
    chunks = [seeds[i::workers] for i in range(workers) if seeds[i::workers]]
    state = None if student is None else {k: v.detach().cpu().clone() for k, v in student.state_dict().items()}
    jobs = [(env_kwargs, c, state, rms, beta, max_steps) for c in chunks]
    if len(jobs) == 1:
        return _rollout(jobs[0])
    # A driver that has started CUDA cannot fork CUDA-using workers: spawn them then (the CPU
    # path keeps the platform's default start method, as every shipped policy was trained).
    ctx = multiprocessing.get_context("spawn") if torch.cuda.is_initialized() else None
    with ProcessPoolExecutor(len(jobs), mp_context=ctx) as ex:
        return [ep for part in ex.map(_rollout, jobs) for ep in part]


def statistics(episodes: list[dict], gamma: float) -> tuple[dict, float]:
    """Observation mean/var per vector key, and the variance of the running discounted
    return exactly as ``VecNormalize`` accumulates it (its reward scale)."""
    rms = {}
    for k in VECTOR_KEYS:
        if k in episodes[0]:
            x = np.concatenate([np.asarray(ep[k], np.float64) for ep in episodes])
            rms[k] = (x.mean(0), x.var(0))
    running = []
    for ep in episodes:
        ret = 0.0
        for r in ep["reward"]:
            ret = ret * gamma + r
            running.append(ret)
    return rms, float(np.var(running))


def _returns(rewards: list[float], gamma: float) -> np.ndarray:
    g, out = 0.0, np.zeros(len(rewards))
    for i in range(len(rewards) - 1, -1, -1):
        g = rewards[i] + gamma * g
        out[i] = g
    return out


def fit(
    policy, episodes: list[dict], rms: dict, ret_var: float, gamma: float, config: ImitationConfig, seed: int = 0
) -> dict:
    """Fit the policy's action mean to the expert's actions and its value head to the
    normalised return-to-go. Returns the final losses."""
    keys = [k for k in episodes[0] if k not in ("action", "reward", "success")]
    data = {k: np.concatenate([np.asarray(ep[k]) for ep in episodes]) for k in keys}
    data = normalise(data, rms)
    dev = policy.device  # the targets go where the policy runs (cpu or cuda)
    actions = torch.as_tensor(
        np.clip(np.concatenate([ep["action"] for ep in episodes]), -1, 1), dtype=torch.float32, device=dev
    )
    scale = math.sqrt(ret_var + 1e-8)
    targets = torch.as_tensor(
        np.concatenate([_returns(ep["reward"], gamma) for ep in episodes]) / scale, dtype=torch.float32, device=dev
    )
    opt = torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
    gen = torch.Generator().manual_seed(seed)
    n = len(actions)
    policy.train()
    losses = {}
    for _ in range(config.epochs):
        perm = torch.randperm(n, generator=gen)
        tot_a = tot_v = 0.0
        for i in range(0, n, config.batch_size):
            idx = perm[i : i + config.batch_size].numpy()
            obs, _ = policy.obs_to_tensor({k: data[k][idx] for k in keys})
            mean = policy.get_distribution(obs).distribution.mean
            value = policy.predict_values(obs).squeeze(-1)
            la = torch.mean((mean - actions[idx]) ** 2)
            lv = torch.mean((value - targets[idx]) ** 2)
            opt.zero_grad()
            (la + 0.5 * lv).backward()
            opt.step()
            tot_a += la.item() * len(idx)
            tot_v += lv.item() * len(idx)
        losses = {"action_mse": tot_a / n, "value_mse": tot_v / n}
    with torch.no_grad():
        policy.log_std.fill_(config.log_std)
    policy.set_training_mode(False)
    return losses


def warm_start(
    model,
    venv,
    env_kwargs: dict,
    config: ImitationConfig,
    seed: int,
    workers: int = 2,
    log=print,
    obs_stats: dict | None = None,
) -> list[dict]:
    """DAgger into ``model.policy``; sets ``venv``'s observation and return statistics.
    Returns one record per round (samples, expert/student success, losses).

    ``obs_stats`` ({key: (mean, var)}): observation statistics to keep instead of the expert
    data's, for a policy that starts from a trained one (``--init-policy``): its weights were
    fitted to those, and the rounds fine-tune it. The return statistics are always the data's."""
    if config.episodes < 1:
        raise ValueError(f"the warm start needs expert episodes, got episodes = {config.episodes}")
    # Seeds of their own: the warm start never drives the episodes PPO or evaluation will.
    seeds = list(range(seed * 100_000 + 50_000, seed * 100_000 + 50_000 + config.episodes))
    data = collect(env_kwargs, seeds, max_steps=config.max_steps, workers=workers)
    history = []
    rms, ret_var = statistics(data, model.gamma)
    if obs_stats is not None:
        rms = {k: obs_stats.get(k, v) for k, v in rms.items()}
    for r in range(config.rounds + 1):
        if r:
            start = seeds[-1] + 1 + (r - 1) * config.round_episodes
            new = collect(
                env_kwargs,
                list(range(start, start + config.round_episodes)),
                student=model.policy,
                rms=rms,
                beta=config.beta,
                max_steps=config.max_steps,
                workers=workers,
            )
            data += new
        else:
            new = data
        losses = fit(model.policy, data, rms, ret_var, model.gamma, config, seed + r)
        rec = {
            "round": r,
            "episodes": len(new),
            "success": float(np.mean([e["success"] for e in new])),
            "samples": int(sum(len(e["action"]) for e in data)),
            **losses,
        }
        history.append(rec)
        log(f"DAgger round {r}: {rec}")
    for k, (mean, var) in rms.items():
        venv.obs_rms[k].mean, venv.obs_rms[k].var, venv.obs_rms[k].count = mean, var, float(rec["samples"])
    venv.ret_rms.var, venv.ret_rms.count = np.float64(ret_var), float(rec["samples"])
    return history
