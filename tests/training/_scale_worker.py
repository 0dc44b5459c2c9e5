"""Run by tests/training/test_scale.py under ``torchrun --nproc_per_node 2`` (gloo, CPU).

Each rank runs three scenarios through the real Trainer and rank 0 writes what the test asserts to
``<out>/results.json``: per-process batch and gradient accumulation, SyncBN, and bit-exact resume with
persistent loader workers. Usage: ``_scale_worker.py OUT_DIR SYNTHETIC_TRAIN_DIR``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import sys
from pathlib import Path

import torch
from torch import nn
from torch.nn.modules.batchnorm import _BatchNorm
from torch.utils.data import Dataset, default_collate

from sbmvtrack.data.loader import LoaderSettings, build_train_loader
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.losses.objective import build_objective
from sbmvtrack.models import build_model
from sbmvtrack.models import checkpoint as ckpt
from sbmvtrack.training import distributed as ddp
from sbmvtrack.training.batches import epoch_batches, release_workers
from sbmvtrack.training.components import Components
from sbmvtrack.training.logger import LOG_NAME, read_log
from sbmvtrack.training.syncbn import count_batchnorms
from sbmvtrack.training.trainer import Trainer

CONFIG = str(Path(__file__).resolve().parents[2] / "configs" / "sbmvtrack_tiny.yaml")
TIMINGS = ("pairs_per_s", "data_s", "step_s")


class RandomPairs(Dataset):
    """Training-batch items as a function of (epoch, index): random images, boxes near the centre."""

    def __init__(self, n: int, t: int, s: int, seed: int = 0, dtype: torch.dtype = torch.float32) -> None:
        self.n, self.t, self.s, self.seed, self.epoch, self.dtype = n, t, s, seed, 0, dtype

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, key):
        epoch, index = key if isinstance(key, tuple) else (self.epoch, key)
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch * 10_007 + index)
        item = {"z1": torch.randn(3, self.t, self.t, generator=g), "z2": torch.randn(3, self.t, self.t, generator=g),
                "x": torch.randn(3, self.s, self.s, generator=g)}
        for view in ("z1", "z2", "x"):
            item[f"{view}_box"] = 0.3 + 0.2 * torch.rand(4, generator=g)
        return {k: v.to(self.dtype) for k, v in item.items()}  # the same draws in either dtype


class PerSampleObjective(nn.Module):
    """A loss that is a plain mean over samples, so accumulation and SyncBN must be exact."""

    def forward(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict]:
        out = model(batch["z1"], batch["z2"], batch["x"])
        per_sample = sum(out[k].float().flatten(1).mean(1) for k in ("score_map", "size_map", "offset_map"))
        per_sample = per_sample + (out["pred_boxes"] - batch["x_box"]).abs().mean(1)
        loss = per_sample.mean()
        return loss, {"loss": loss.detach(), "loss_track": loss.detach()}


def keep_bn_in_eval(model: nn.Module) -> nn.Module:
    """model.train() leaves every BatchNorm in eval mode (running statistics, no batch statistics)."""
    plain_train = model.train

    def train(mode: bool = True) -> nn.Module:
        plain_train(mode)
        for m in model.modules():
            if isinstance(m, _BatchNorm):
                m.eval()
        return model

    model.train = train
    return model


def factory(objective: str = "per_sample", bn_eval: bool = False, dtype: torch.dtype = torch.float32):
    """``dtype=torch.float64`` for the checks of equal results from different batch shapes or layouts:
    those run other kernels, and in float32 their ulp-level difference can round a neuron's
    pre-activation at x.5 the other way, which changes every later layer (float64 has no such ties)."""
    def make(cfg, paths_file, info, batch_per_rank):
        model = build_model(cfg.model).to(dtype)
        if bn_eval:
            keep_bn_in_eval(model)
        obj = PerSampleObjective() if objective == "per_sample" else build_objective(cfg.loss, model)
        data = RandomPairs(cfg.data.pairs_per_epoch, cfg.model.template_size, cfg.model.search_size, dtype=dtype)
        loader = build_train_loader(data, LoaderSettings(batch_per_rank, 0, cfg.train.seed, info.rank, info.world_size))
        return Components(model, obj, data, loader)

    return make


def tiny(*overrides: str):
    base = ["train.device=cpu", "train.ckpt_every_minutes=0", "train.ckpt_every_epochs=0", "train.log_every=1",
            "train.warmup_epochs=0", "model.train_layout=column_left", "data.num_workers=0"]
    return load_config(CONFIG, [*base, *overrides])


def first_step_gradients(trainer: Trainer) -> tuple[dict[str, torch.Tensor], int]:
    trainer.model.train()
    trainer.objective.train()
    micro = list(itertools.islice(epoch_batches(trainer.loader, trainer.dataset, 0, 0), trainer.tc.accum_steps))
    trainer.compute_gradients(micro)
    grads = {n: p.grad.detach().clone() for n, p in trainer.model.named_parameters() if p.grad is not None}
    return grads, int(micro[0]["x"].shape[0])


def close(trainer: Trainer) -> None:
    release_workers(trainer.loader)
    if trainer.info.is_main:
        trainer.log.close()


def max_rel_diff(a: dict, b: dict) -> float:
    """Largest gradient difference relative to the largest gradient (a per-tensor ratio would blow up on
    the biases before a BatchNorm, whose true gradient is 0 and whose computed one is rounding noise)."""
    assert a.keys() == b.keys()
    scale = max(float(b[k].abs().max()) for k in b)
    return max(float((a[k] - b[k]).abs().max()) for k in a) / scale


def grad_norm(grads: dict) -> float:
    return float(torch.sqrt(sum((g.double() ** 2).sum() for g in grads.values())))


def accumulation(info: ddp.DistInfo, out: Path) -> dict:
    f = factory(bn_eval=True, dtype=torch.float64)
    accum = Trainer(tiny("train.batch_size=8", "train.accum_steps=2", "data.pairs_per_epoch=64"),
                    out / "accum", factory=f, info=info)
    big = Trainer(tiny("train.batch_size=16", "data.pairs_per_epoch=64"), out / "big", factory=f, info=info)
    (ga, batch_a), (gb, batch_b) = first_step_gradients(accum), first_step_gradients(big)
    close(accum)
    close(big)
    # The real loop under DDP: one step, logged with its global batch.
    summary = Trainer(tiny("train.batch_size=8", "train.accum_steps=2", "data.pairs_per_epoch=64",
                           "train.max_steps=1"), out / "logged", factory=f, info=info).run()
    record = read_log(out / "logged" / LOG_NAME)[0] if info.is_main else {}
    return {"loader_batch": [batch_a, batch_b], "max_rel_diff": max_rel_diff(ga, gb), "grad_norm": grad_norm(gb),
            "iters_per_epoch": [accum.iters_per_epoch, big.iters_per_epoch],
            "summary_global_batch": summary["global_batch"], "summary_batch_size": summary["batch_size"],
            "logged_global_batch": record.get("global_batch")}


def buffer_hash(model: nn.Module) -> str:
    h = hashlib.sha256()
    for name, b in sorted(model.named_buffers()):
        if b.is_floating_point():
            h.update(name.encode())
            h.update(b.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def sync_bn(info: ddp.DistInfo, out: Path) -> dict:
    # (1) The gradient and the running statistics equal those of one process holding both ranks' batches.
    cfg = tiny("train.batch_size=4", "data.pairs_per_epoch=8", "train.sync_bn=true")
    trainer = Trainer(cfg, out / "sync_grad", factory=factory(dtype=torch.float64), info=info)
    grads, _ = first_step_gradients(trainer)
    close(trainer)
    torch.manual_seed(cfg.train.seed)  # the trainer's factory builds the model right after this seed
    reference = build_model(cfg.model).double().train()
    data = RandomPairs(8, cfg.model.template_size, cfg.model.search_size, dtype=torch.float64)
    full = default_collate([data[(0, i)] for i in range(8)])
    PerSampleObjective()(reference, full)[0].backward()
    ref_grads = {n: p.grad for n, p in reference.named_parameters() if p.grad is not None}
    stats = [k for k in reference.state_dict() if k.endswith(("running_mean", "running_var"))]
    mine, ref = trainer.model.state_dict(), reference.state_dict()
    stats_diff = max(float((mine[k] - ref[k]).abs().max()) for k in stats)
    # (2) The real objective (EWSB + MVTM, random layouts: two canvas orientations) trains two steps.
    cfg = tiny("train.batch_size=2", "data.pairs_per_epoch=8", "train.sync_bn=true", "train.max_steps=2",
               "model.train_layout=random")
    trainer = Trainer(cfg, out / "sync_run", factory=factory("real"), info=info)
    summary = trainer.run()
    return {"max_rel_diff": max_rel_diff(grads, ref_grads), "grad_norm": grad_norm(ref_grads),
            "running_stats_max_abs_diff": stats_diff, "bn_classes": count_batchnorms(trainer.model),
            "plain_bn_count": sum(count_batchnorms(build_model(cfg.model)).values()),
            "steps": summary["steps"], "nan_steps": summary["nan_steps"],
            "fingerprints": summary["rank_fingerprints"],
            "buffer_hashes": ddp.all_gather_objects(buffer_hash(trainer.model), info)}


def same(a, b) -> bool:
    """Bitwise equality of nested state (tensors, dicts, lists, plain values)."""
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def resume(info: ddp.DistInfo, out: Path, data: str) -> dict:
    def cfg(*extra: str):
        return load_config(CONFIG, [
            f"data.datasets=[{{name: got10k, root: '{data}', split: train}}]", "data.pairs_per_epoch=8",
            "train.batch_size=2", "data.num_workers=1", "train.epochs=10", "train.warmup_epochs=1",
            "train.log_every=1", "train.ckpt_every_epochs=1", "train.ckpt_every_minutes=0", "train.device=cpu",
            "loss.mvtm.mode='off'", *extra])  # EWSB + random layouts (the objective's generator) stay on

    worker_pids: dict[str, list[list[int]]] = {}

    def run(name: str, *extra: str, resume: bool = False) -> dict:
        trainer = Trainer(cfg(*extra), out / name, resume=resume, info=info)
        pids = worker_pids.setdefault(name, [])
        plain_epoch = trainer._run_epoch

        def epoch_then_record(bar):
            plain_epoch(bar)
            iterator = getattr(trainer.loader, "_iterator", None)
            pids.append(sorted(w.pid for w in getattr(iterator, "_workers", [])))

        trainer._run_epoch = epoch_then_record
        return trainer.run()

    # 8 pairs / (2 pairs x 2 ranks) = 2 steps per epoch: 3 steps cross into epoch 1
    run("straight", "train.max_steps=3")
    run("split", "train.max_steps=1")  # stops in the middle of epoch 0
    resumed = run("split", "train.max_steps=3", resume=True)
    run("restarting", "train.max_steps=3", "data.persistent_workers=false")
    result = {"resumed_from": resumed["resumed_from"], "worker_pids": worker_pids}
    if info.is_main:
        states = {n: ckpt.load_checkpoint(ckpt.latest_checkpoint(out / n)) for n in ("straight", "split", "restarting")}
        logs = {n: [{k: v for k, v in r.items() if k not in TIMINGS} for r in read_log(out / n / LOG_NAME)]
                for n in states}
        ref = states["straight"]
        result["steps"] = {n: s["step"] for n, s in states.items()}
        result["equal_to_straight"] = {n: all(same(ref[part], s[part]) for part in ("model", "objective", "optimizer"))
                                       for n, s in states.items()}
        result["logs_equal_to_straight"] = {n: logs[n] == logs["straight"] for n in logs}
        result["log_steps"] = {n: [r["step"] for r in logs[n]] for n in logs}
    return result


def main() -> None:
    out, data = Path(sys.argv[1]), sys.argv[2]
    torch.set_num_threads(1)
    with ddp.process_group("cpu") as info:
        results = {"world_size": info.world_size, "accumulation": accumulation(info, out / "accum"),
                   "sync_bn": sync_bn(info, out / "sync"), "resume": resume(info, out / "resume", data)}
        if info.is_main:
            (out / "results.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
