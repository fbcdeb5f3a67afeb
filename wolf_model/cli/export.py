"""`wolf export`: export a world-model checkpoint's inference path (TorchScript / ONNX)."""

from __future__ import annotations

import argparse

from wolf_cli.validation import checkpoint_file, output_file


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="export the world model for onboard inference (.pt TorchScript or .onnx)",
    )
    p.add_argument(
        "--checkpoint", type=checkpoint_file, required=True, help="training checkpoint (ckpt_*.pt)"
    )
    p.add_argument(
        "--out",
        type=output_file(".pt", ".ts", ".torchscript", ".onnx"),
        required=True,
        help="model.pt (TorchScript) or model.onnx (needs onnx)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wolf_model.export import export

    args.out.parent.mkdir(parents=True, exist_ok=True)
    for path in export(args.checkpoint, args.out):
        print(f"wrote {path}")
    return 0
