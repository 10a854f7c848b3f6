"""What a training checkpoint's online network believes against what its replay holds: the Q(s, a)
estimates on transitions drawn from its own replay (by priority, as training draws them), beside the
largest reward the replay holds and the largest discounted return such rewards allow, r_max / (1 - γ).
An estimate far above that bound is not learned from the data: the network has diverged.

    python results/paper/replay_q.py CHECKPOINT...
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from qrkit.agents.agent import Agent, autocast, build_replay
from qrkit.agents.checkpoint import load_checkpoint, trained_configs

ROWS, BATCH = 1024, 64


def main(paths: list[str]) -> None:
    torch.set_num_threads(1)
    for path in paths:
        payload = load_checkpoint(path)
        sim, config = trained_configs(payload)
        agent = Agent(config, sim)
        agent.load_state_dict(payload["agent"])
        replay = build_replay(config, sim, seed=0)
        replay.load_state_dict(payload["replay"])
        rng = np.random.default_rng(0)
        taken, best = [], []
        for _ in range(ROWS // BATCH):
            batch = replay.sample(BATCH, 1.0, rng)
            with torch.no_grad(), autocast(config.precision, agent.device):
                q = agent.online(agent._tensors(batch.observation), agent.tau).float().mean(-1)  # (B, A)
            taken.append(q[torch.arange(BATCH), torch.from_numpy(batch.action)].numpy())
            best.append(q.max(1).values.numpy())
        stored = payload["replay"]
        rewards = np.asarray(stored["rewards"])[np.asarray(stored["steps"]) >= 1]  # slots that end a transition
        r_max = float(rewards.max())
        bound = max(r_max, 0.0) / (1 - config.gamma)
        q_taken, q_best = np.concatenate(taken), np.concatenate(best)
        print(f"{path}: step {int(payload['step'])}, replay of {len(rewards)} transitions, "
              f"{int((rewards >= sim.reward.goal_reward).sum())} with the goal reward")
        print(f"  Q(s, a) of the actions taken: mean {q_taken.mean():.2f}, 5-95 % {np.percentile(q_taken, 5):.2f} "
              f"to {np.percentile(q_taken, 95):.2f}; max_a Q(s, a): mean {q_best.mean():.2f}")
        print(f"  largest reward in the replay {r_max:.2f}: no discounted return above {bound:.2f} "
              f"(gamma {config.gamma}); rows above it: {(q_taken > bound).mean():.0%}")


if __name__ == "__main__":
    main(sys.argv[1:])
