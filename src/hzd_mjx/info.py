"""`python -m hzd_mjx.info`: what is installed, what the model is, what a checkpoint holds.

    python -m hzd_mjx.info                         # human-readable summary
    python -m hzd_mjx.info --json                  # the same as JSON (keys model.nq, policy.num_params, ...)
    python -m hzd_mjx.info --variant feet          # the training collision model
    python -m hzd_mjx.info --export-xml cassie.xml # an MJCF to open in MuJoCo's viewer
    python -m hzd_mjx.info --checkpoint runs/smoke # adds checkpoint.generation, .best_return, .params_sha256

Exit status: 0 done, 1 writing --export-xml failed, 2 bad input (options, the checkpoint); errors are one line.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import os
import pathlib
import platform
import sys

from hzd_mjx import usage

HELP_EXAMPLES = (
    "python -m hzd_mjx.info                                          # model, versions, JAX devices, policy",
    "python -m hzd_mjx.info --json --checkpoint checkpoints/cassie_walk   # adds checkpoint.generation, .params_sha256",
    "python -m hzd_mjx.info --export-xml cassie.xml                  # an MJCF to open in MuJoCo's viewer",
)

PACKAGES = ("hzd_mjx", "jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "orbax-checkpoint", "numba",
            "numpy")


def model_section(variant: str, timestep: float) -> dict:
    import mujoco

    from hzd_mjx.robot import cassie

    model = cassie.make_model(variant, timestep)
    return {
        "variant": variant,
        "total_mass_kg": round(float(mujoco.mj_getTotalmass(model)), 6),
        "nq": int(model.nq),
        "nv": int(model.nv),
        "nu": int(model.nu),
        "equality_constraints": int(model.neq),
        "contact_pairs": len(cassie.candidate_contact_pairs(model)),
        "timestep_s": float(model.opt.timestep),
        "solver": "Newton",
    }


def cpu_name() -> str:
    """The CPU's model name (Linux /proc/cpuinfo; elsewhere `platform.processor()`, or "cpu")."""
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "cpu"


def machine_section() -> dict:
    return {"cpu": cpu_name(), "cores": os.cpu_count(), "platform": platform.platform()}


def versions_section() -> dict:
    versions = {}
    for package in PACKAGES:
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    return versions


def jax_section() -> dict:
    import jax

    return {"backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()],
            "process_count": jax.process_count()}


def policy_section() -> dict:
    from hzd_mjx import config as config_lib
    from hzd_mjx.hzd import policy

    net = policy.make_policy(config_lib.Config().policy)
    return {"num_inputs": int(net.num_inputs), "num_outputs": int(net.num_outputs), "num_params": int(net.num_params)}


def checkpoint_section(path: str) -> dict:
    from hzd_mjx import checkpoint

    theta, config_dict, metadata = checkpoint.load_params(path)
    return {
        "path": str(checkpoint.resolve_checkpoint(path)),
        "generation": int(metadata["generation"]),
        "best_return": float(metadata["best_return"]),
        "params_sha256": checkpoint.params_sha256(theta),
        "num_params": int(theta.size),
    }


def _print_human(info: dict) -> None:
    for section, values in info.items():
        print(f"{section}:")
        if isinstance(values, dict):
            for key, value in values.items():
                print(f"  {key}: {value}")
        else:
            print(f"  {values}")


def main(argv: list[str] | None = None) -> int:
    parser = usage.ArgumentParser(prog="python -m hzd_mjx.info", description=__doc__.splitlines()[0],
                                  formatter_class=argparse.RawDescriptionHelpFormatter,
                                  epilog=usage.help_epilog(HELP_EXAMPLES, __doc__.split("\n\n", 2)[2]))
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument("--variant", choices=("full", "feet"), default="full", help="collision model (default full)")
    parser.add_argument("--timestep", type=float, default=0.0005, help="physics timestep, s (default 0.0005)")
    parser.add_argument("--export-xml", metavar="FILE", help="write the model as MJCF to FILE")
    parser.add_argument("--checkpoint", metavar="PATH", help="a checkpoint or run directory to describe")
    try:
        args = parser.parse_args(argv)
        if not (math.isfinite(args.timestep) and args.timestep > 0):
            raise usage.UsageError(f"--timestep: must be a finite number > 0, got {args.timestep}")
        if args.export_xml:
            usage.check_writable_file(args.export_xml, "--export-xml")
    except usage.UsageError as error:
        print(f"error: {error}", file=sys.stderr)
        return usage.EXIT_USAGE

    info = {"model": model_section(args.variant, args.timestep), "machine": machine_section(),
            "versions": versions_section(), "jax": jax_section(), "policy": policy_section()}
    if args.checkpoint:
        from hzd_mjx.checkpoint import CheckpointError

        try:
            info["checkpoint"] = checkpoint_section(args.checkpoint)
        except (CheckpointError, FileNotFoundError, ValueError) as error:
            print(f"error: --checkpoint: {error}", file=sys.stderr)
            return usage.EXIT_USAGE
    if args.export_xml:
        from hzd_mjx.robot import cassie

        path = pathlib.Path(args.export_xml)
        try:
            path.write_text(cassie.make_spec(args.variant, args.timestep).to_xml())
        except OSError as error:
            print(f"error: --export-xml: {error}", file=sys.stderr)
            return usage.EXIT_FAILURE
        info["exported_xml"] = str(path)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        _print_human(info)
    return 0


if __name__ == "__main__":
    sys.exit(main())
