"""The distributed learner without any physics engine: one PPO + ABC update per rank under DDP, then every rank's
weights and normalizers compared bit for bit. Needs only torch, so it runs on a bare GPU machine:

    torchrun --standalone --nproc-per-node "$(nvidia-smi -L | wc -l)" bench/dist_check.py cuda   # NCCL
    torchrun --standalone --nproc-per-node 2 bench/dist_check.py cpu                              # gloo
"""

from __future__ import annotations

import os
import sys

import torch

from asp.learn.distributed import digest, processes
from asp.learn.networks import ActorCritic, NetworkConfig, Obs
from asp.learn.ppo import PPO
from asp.learn.storage import DemoStorage, RolloutStorage

T, N, K = 8, 6, 3


def _obs(g: torch.Generator, dev: torch.device, *lead: int) -> Obs:
    return {"robot": torch.randn(*lead, 5, generator=g).to(dev), "objects": torch.randn(*lead, K, 4, generator=g).to(dev),
            "obj_mask": torch.ones(*lead, K, dtype=torch.bool, device=dev)}


def main(device: str) -> None:
    """One update on each rank's own random data; rank 0 prints whether all ranks agree."""
    with processes(True, device, 60.0) as ctx:
        dev = ctx.device
        torch.manual_seed(0)
        agent = ActorCritic(5, 4, NetworkConfig(embed_size=16, hidden_size=16, mlp_layers=1, lstm_size=8)).to(dev)
        ppo = PPO(agent)
        ppo.model, ppo.reduce = ctx.wrap(agent), ctx.reduce
        g = torch.Generator().manual_seed(ctx.rank)
        st = RolloutStorage(T, N, 5, K, 4, device=dev)
        st.start(agent.initial_state(N, dev))
        no = torch.zeros(N, dtype=torch.bool, device=dev)
        for _ in range(T):
            o = _obs(g, dev, N)
            a, logp, v, _ = agent.act(o, agent.initial_state(N, dev), no)
            st.add(o, a, logp, v, torch.randn(N, generator=g).to(dev), no, no)
        st.compute_returns(torch.zeros(N, device=dev))
        demos = DemoStorage(_obs(g, dev, 4, 3), torch.randint(0, 11, (4, 3, 6), generator=g).to(dev),
                            torch.ones(4, 3, dtype=torch.bool, device=dev))
        before = digest({0: agent})
        metrics = ppo.update(st, demos)
        after = ctx.gather(digest({0: agent}))
        if ctx.is_main:
            print(f"torch {torch.__version__}, {ctx.world_size} rank(s) on {dev} ({torch.distributed.get_backend()}), "
                  f"NCCL_NVLS_ENABLE={os.environ.get('NCCL_NVLS_ENABLE')}, model {type(ppo.model).__name__}")
            print(f"loss {metrics['loss']:.4f}, abc_loss {metrics['abc_loss']:.4f}, weights changed: "
                  f"{after[0] != before}, normalizer count {agent.policy.robot_norm.count.item():.0f} "
                  f"(expected {T * N * ctx.world_size})")
            print("all ranks identical" if len(set(after)) == 1 else f"RANKS DIFFER: {after}")
            if len(set(after)) != 1:
                raise SystemExit(1)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "cuda")
