"""Export of the inference path for onboard use: TorchScript (always) and ONNX (optional).

Two graphs, both deterministic (categorical modes, as in inference.py):
  observe_step(h (1, D), z (1, S, K), prev_action (1, 4), obs (1, 96, 96) int64,
               is_first (1,) bool) -> (h, z)
  predict(h (1, D), z (1, S, K), obs (1, 96, 96) int64 the last observation, actions (N, 4))
          -> calibrated probs (N, 3, 96, 96)
TorchScript: one file with both methods (`torch.jit.load(p).predict(...)`).
ONNX (`.onnx`): two files `<stem>.observe.onnx` and `<stem>.predict.onnx`, N dynamic.
A memory model (ModelConfig.memory) has a third method and a longer predict:
  memory_step(memory (1, 96, 96) int64, offset (1, 2) float64, obs, prev_action, is_first)
          -> (memory, offset)   (RSSM.memory_update; after observe_step of the same scan)
  predict(h, z, obs, actions, memory, offset) -> probs
(TorchScript only; its metadata says "memory": true.)
"""

from __future__ import annotations

import copy
import json
import os
import warnings
from pathlib import Path

import torch
from torch import nn

from wolf_model.errors import ModelError
from wolf_model.rssm import RSSM, State

EXPORT_META = "wolf_model.json"  # extra file in a TorchScript export: state and space sizes


class InferenceGraph(nn.Module):
    """The inference path of an RSSM as plain-tensor methods (traceable)."""

    def __init__(self, model: RSSM) -> None:
        super().__init__()
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)  # exported graphs are inference only

    def observe_step(self, h, z, prev_action, obs, is_first):
        e = self.model.encode(obs)
        state, _, _ = self.model.obs_step(State(h, z), prev_action, e, is_first, sample=False)
        return state.h, state.z

    def predict(self, h, z, obs, actions, memory=None, offset=None):
        mem = None if memory is None else (memory, offset)
        return self.model.predict_branches(State(h, z), obs, actions, mem)  # the planner's path

    def memory_step(self, memory, offset, obs, prev_action, is_first):
        return self.model.memory_update(memory, offset, obs, prev_action, is_first)

    def forward(self, h, z, obs, actions):
        return self.predict(h, z, obs, actions)


def example_inputs(model: RSSM, n: int = 8):
    cfg = model.cfg
    g = torch.Generator().manual_seed(0)
    h = torch.randn(1, cfg.deter, generator=g)
    z = torch.nn.functional.one_hot(
        torch.randint(cfg.classes, (1, cfg.stoch), generator=g), cfg.classes
    ).float()
    obs = torch.randint(cfg.obs_classes, (1, cfg.obs_size, cfg.obs_size), generator=g)
    out = {
        "observe_step": (h, z, torch.randn(1, 4, generator=g), obs, torch.tensor([False])),
        "predict": (h, z, obs, torch.randn(n, 4, generator=g)),
    }
    if cfg.memory:
        memory = torch.randint(cfg.obs_classes, (1, cfg.obs_size, cfg.obs_size), generator=g)
        offset = torch.rand(1, 2, generator=g, dtype=torch.float64) - 0.5
        out["predict"] = (*out["predict"], memory, offset)
        out["memory_step"] = (memory, offset, obs, torch.randn(1, 4, generator=g),
                              torch.tensor([False]))  # fmt: skip
    return out


def export_torchscript(model: RSSM, path: str | os.PathLike) -> Path:
    """Trace both methods into one TorchScript file."""
    graph = InferenceGraph(model)
    # TorchScript is deprecated upstream (torch >= 2.9) but still the one format that loads
    # in plain libtorch onboard; silence the notice here, ONNX is the forward path.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace_module(graph, example_inputs(model), check_trace=False)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    cfg = model.cfg
    spaces = {
        "deter": cfg.deter,
        "stoch": cfg.stoch,
        "classes": cfg.classes,
        "obs_size": cfg.obs_size,
        "obs_classes": cfg.obs_classes,
        "action_dim": cfg.action_dim,
        "memory": cfg.memory,
    }
    traced.save(str(p), _extra_files={EXPORT_META: json.dumps(spaces)})
    return p


def export_onnx(model: RSSM, path: str | os.PathLike) -> list[Path]:
    """Two ONNX graphs next to `path` (needs the `onnx` extra)."""
    if model.cfg.memory:
        raise ModelError("a memory model (-memory) exports to TorchScript only; use --out x.pt")
    try:
        import onnx  # noqa: F401
    except ModuleNotFoundError:
        raise ModelError("ONNX export needs the onnx extra: pip install -e '.[onnx]'") from None
    graph = InferenceGraph(model)
    ex = example_inputs(model)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)

    class _Obs(nn.Module):
        def __init__(self, g):
            super().__init__()
            self.g = g

        def forward(self, h, z, a, o, f):
            return self.g.observe_step(h, z, a, o, f)

    outs = [p.with_suffix(".observe.onnx"), p.with_suffix(".predict.onnx")]
    # The legacy (TorchScript-based) exporter needs no onnxscript; it warns that it is legacy.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            _Obs(graph), ex["observe_step"], str(outs[0]),
            input_names=["h", "z", "prev_action", "obs", "is_first"], output_names=["h_out", "z_out"],
            dynamo=False,
        )  # fmt: skip
        torch.onnx.export(
            graph, ex["predict"], str(outs[1]),
            input_names=["h", "z", "obs", "actions"], output_names=["probs"],
            dynamic_axes={"actions": {0: "n"}, "probs": {0: "n"}}, dynamo=False,
        )  # fmt: skip
    return outs


def export(checkpoint: str | os.PathLike, out: str | os.PathLike) -> list[Path]:
    """Export a training checkpoint to `out` (.pt / .ts: TorchScript; .onnx: ONNX)."""
    from wolf_model.train import load_checkpoint, model_from_checkpoint

    model = model_from_checkpoint(load_checkpoint(checkpoint))
    suffix = Path(out).suffix.lower()
    if suffix in (".pt", ".ts", ".torchscript"):
        return [export_torchscript(model, out)]
    if suffix == ".onnx":
        return export_onnx(model, out)
    raise ModelError(f"unknown export format {suffix!r}; use .pt (TorchScript) or .onnx")
