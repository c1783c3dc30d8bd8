"""DistributedDataParallel with 2 gloo processes (torch.multiprocessing spawn, as torchrun would run them)."""

import os
import socket

import torch
import torch.multiprocessing as mp

from baselines import deepvo
from vobench.learning.distributed import EpochShardSampler, setup_distributed, teardown_distributed


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(rank, world, port):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world),
                      LOCAL_RANK=str(rank), LOCAL_WORLD_SIZE=str(world))


def _batch(dataset, indices):
    return torch.utils.data.default_collate([dataset[i] for i in indices])


def _grad_worker(rank, world, port, config, sequences, out):
    _env(rank, world, port)
    ctx = setup_distributed("cpu")
    try:
        torch.manual_seed(0)
        method = deepvo.build_method(config)
        net = torch.nn.parallel.DistributedDataParallel(method.model)
        net.eval()  # BN on running statistics: per-process batch statistics would differ from one big batch
        dataset = method.train_dataset(sequences)
        mine = EpochShardSampler(len(dataset), 0, 0, rank, world).shard()[:2]
        loss, _ = method.loss(net, _batch(dataset, mine), ctx.device)
        loss.backward()
        if rank == 0:
            torch.save({k: p.grad for k, p in method.model.named_parameters()}, out)
    finally:
        teardown_distributed(ctx)


def _train_worker(rank, world, port, config, sequences, out_dir):
    from vobench.learning.trainer import train

    _env(rank, world, port)
    result = train("baselines.deepvo", sequences[:2], sequences[2:], out_dir, config=config, progress=False)
    torch.save(result.config.image_mean, os.path.join(out_dir, f"mean{rank}.pt"))
    torch.save({"steps": result.global_step, "state": result.model.state_dict()},
               os.path.join(out_dir, f"params{rank}.pt"))


def test_ddp_gradient_equals_single_process_gradient(tiny_sequences, tiny_config, tmp_path):
    config = tiny_config(conv_dropout=(0.0,) * 9, lstm_dropout=0.0, image_mean=(0.0,) * 3, image_std=(0.25,) * 3)
    out = tmp_path / "ddp_grads.pt"
    mp.spawn(_grad_worker, args=(2, _free_port(), config, tiny_sequences[:2], str(out)), nprocs=2, join=True)
    ddp_grads = torch.load(out, weights_only=True)

    torch.manual_seed(0)
    method = deepvo.build_method(config)
    method.model.eval()
    dataset = method.train_dataset(tiny_sequences[:2])
    both = (EpochShardSampler(len(dataset), 0, 0, 0, 2).shard()[:2]
            + EpochShardSampler(len(dataset), 0, 0, 1, 2).shard()[:2])
    loss, _ = method.loss(method.model, _batch(dataset, both), torch.device("cpu"))
    loss.backward()
    for name, p in method.model.named_parameters():
        torch.testing.assert_close(ddp_grads[name], p.grad, rtol=1e-5, atol=1e-7, msg=name)


def test_trainer_runs_under_two_gloo_processes(tiny_sequences, tiny_config, tmp_path):
    config = tiny_config(epochs=1)
    out_dir = tmp_path / "run"
    out_dir.mkdir()
    mp.spawn(_train_worker, args=(2, _free_port(), config, tiny_sequences, str(out_dir)), nprocs=2, join=True)
    # rank 0 alone wrote the run files; both ranks measured the same statistics and ended with the same parameters
    names = sorted(p.name for p in out_dir.iterdir())
    assert {"last.pt", "best.pt", "history.json", "run.json"} <= set(names)
    assert not [n for n in names if n.endswith(".tmp")]
    assert torch.load(out_dir / "mean0.pt") == torch.load(out_dir / "mean1.pt")
    r0, r1 = torch.load(out_dir / "params0.pt"), torch.load(out_dir / "params1.pt")
    assert r0["steps"] == r1["steps"]
    from vobench.learning.checkpoint import load_checkpoint

    blob = load_checkpoint(out_dir / "last.pt", "deepvo")
    for key, value in blob["model"].items():
        if key.endswith(("weight", "bias")) and "running" not in key:  # parameters (BN buffers stay per-process)
            assert torch.equal(r0["state"][key], value) and torch.equal(r1["state"][key], value), key
    assert blob["world_size"] == 2 and len(blob["rng"]) == 2
    # 18 windows sharded over 2 processes, batch 4 per process: ceil(9 / 4) = 3 steps
    assert blob["global_step"] == 3
