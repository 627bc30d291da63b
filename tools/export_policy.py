#!/usr/bin/env python3
"""Build a checkpoint's int8 inference graphs into <ckpt>/export/ (calibrated, gated; see policy/export.py).

    python tools/export_policy.py runs/train/tp                  # calibrate on the dataset the checkpoint names
    python tools/export_policy.py runs/train/tp --data other.hdf5 --force

The U-Net body and each camera's ResNet are quantized by ONNX Runtime's static quantization (int8 weights per
output channel, uint8 activations with ranges calibrated on the training demos' windows), then gated: on the
validation demos' windows the int8 chunk must stay within 1 % of each dimension's normalized spread (95th
percentile) of the fp32 chunk at 1 and 10 NFE, with the same noise. export.json records the hash of
weights.safetensors it was made from (a later load rebuilds it when they differ), the calibration data and the
gate's numbers. The policy parameter `backend` (auto | int8) then uses it; a failed gate means fp32.
Exit status: 0 int8 passed the gate, 1 it did not (fp32 will run), 2 bad checkpoint or no calibration data.
"""

from __future__ import annotations

import argparse
import json
import sys

from tp_policy_node.checkpoint import CheckpointError
from tp_policy_node.policy.export import GATE_FRACTION, ExportConfig, ExportError, export_dir
from tp_policy_node.policy.policy import export_policy


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("ckpt", help="checkpoint directory or training run directory (its latest)")
    p.add_argument("--data", help="dataset HDF5 to calibrate and gate on (default: the one the checkpoint names)")
    p.add_argument("--calib-windows", type=int, default=ExportConfig.calib_windows)
    p.add_argument("--gate-windows", type=int, default=ExportConfig.gate_windows)
    p.add_argument("--no-encoder", action="store_true", help="quantize the U-Net only")
    p.add_argument("--gate-fraction", type=float, default=GATE_FRACTION,
                   help=f"the gate's bound in normalized units (default {GATE_FRACTION}); a looser one is recorded")
    p.add_argument("--threads", type=int, help="ONNX Runtime threads for the gate")
    p.add_argument("--force", action="store_true", help="rebuild even if the export is current")
    args = p.parse_args(argv)
    config = ExportConfig(calib_windows=args.calib_windows, gate_windows=args.gate_windows,
                          quantize_encoder=not args.no_encoder, gate_fraction=args.gate_fraction)
    try:
        record = export_policy(args.ckpt, args.data, config, args.threads, force=args.force)
    except (CheckpointError, ExportError, ValueError) as exc:
        print(f"export_policy.py: {exc}", file=sys.stderr)
        return 2
    for gate in record["gate"]["candidates"]:
        worst = {n: max(v) for n, v in gate["p95_by_nfe"].items()}
        print(f"{gate['candidate']}: worst 95th-percentile error per NFE "
              f"{json.dumps({n: round(v, 5) for n, v in worst.items()})} (gate {gate['fraction']}): "
              f"{'PASSED' if gate['passed'] else 'failed'}")
    int8 = record["int8"]
    print(json.dumps({"export": str(export_dir(_ckpt_dir(args.ckpt))), "weights_sha256": record["weights_sha256"],
                      "int8_passed": int8["passed"], "parts": int8["parts"], "reason": int8["reason"],
                      "files": record["files"], "build_s": record["build_s"]}, indent=1))
    return 0 if int8["passed"] else 1


def _ckpt_dir(path):
    from tp_policy_node.checkpoint import resolve_checkpoint_dir

    return resolve_checkpoint_dir(path)


if __name__ == "__main__":
    sys.exit(main())
