"""Run with XLA_FLAGS=--xla_force_host_platform_device_count=4 (test_parallel.py):
trains seeds sharded over 4 CPU devices and, for comparison, the same seeds
unsharded with the same per-device batch; prints the results as JSON."""

import json
import sys

import jax
import numpy as np

from jbtd3 import parallel, resolve
from jbtd3.train import make_train


def run(trainer, cfg, layout, keys):
    init, chunk = parallel.programs(trainer, layout)
    state = init(keys)
    rets = []
    for c in range(cfg.num_calls):
        state, m, ret = chunk(state, np.int32(c))
        rets.append(np.asarray(parallel.gather(ret)).mean(-1))
    actor = np.asarray(parallel.gather(state.agent.actor[0]["w"]))
    return np.stack(rets, 1), actor, state


def grid_main():
    """The figure scripts' grid: 2 settings x 3 seeds = 6 members on 4 devices (8
    run, padded), and the same grid on one device."""
    import dataclasses

    from jbtd3 import grid

    cfg = resolve({"env": "point", "seeds": 3, "total_steps": 500, "eval_every": 500,
                   "warmup_steps": 300})
    settings = [("fixed", 0.25, 0.0), ("learned", 0.5, 0.05)]
    quiet = lambda *a: None  # noqa: E731
    sharded = grid.run_grid(cfg, settings, 3, log=quiet)
    alone = grid.run_grid(dataclasses.replace(cfg, devices="1"), settings, 3, log=quiet)
    print(json.dumps({k: {"eval": r["eval"].tolist(), "beta": r["beta"].tolist()}
                      for k, r in (("sharded", sharded), ("alone", alone))}))


def main():
    if sys.argv[1] == "grid":
        return grid_main()
    seeds, per_device = int(sys.argv[1]), int(sys.argv[2])
    cfg = resolve({"env": "point", "seeds": seeds, "total_steps": 500, "eval_every": 500,
                   "warmup_steps": 300})
    trainer = make_train(cfg)
    layout = parallel.make_layout(seeds, 4)
    keys = parallel.seed_keys(cfg.seed, layout.padded)
    rets, actor, state = run(trainer, cfg, layout, keys)
    shard_devices = sorted({d.id for d in state.agent.beta.value.sharding.device_set})
    # unsharded: the same seeds in groups of the per-device batch
    alone = parallel.make_layout(per_device, 1)
    ref_rets, ref_actor = [], []
    for i in range(0, layout.padded, per_device):
        r, a, _ = run(trainer, cfg, alone, keys[i : i + per_device])
        ref_rets.append(r)
        ref_actor.append(a)
    print(json.dumps({
        "padded": layout.padded, "devices": shard_devices, "n_devices": jax.device_count(),
        "rets": rets.tolist(), "ref_rets": np.concatenate(ref_rets).tolist(),
        "actor_max_diff": float(np.abs(actor - np.concatenate(ref_actor)).max()),
    }))


if __name__ == "__main__":
    main()
