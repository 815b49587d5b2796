#!/usr/bin/env python3
"""Reference values from Pinocchio for the Rust robot model.

Builds the arm from config/robot/iiwa14.urdf, adds the TCP the way the Rust model
does (the flange link `lbr_link_ee` followed by the SoftHand's palm offset from
config/robot/iiwa14-softhand.toml) and evaluates, at random joint positions and
velocities within the URDF limits: flange and TCP poses, the TCP Jacobian
(LOCAL_WORLD_ALIGNED, linear rows first), M (CRBA), g and C(q, q̇) q̇
(= nonLinearEffects − g). Arm only: the tool's inertia is not attached, so the
numbers follow from the URDF alone.

  golden.py generate         rewrite the committed golden file
  golden.py check            regenerate into a temporary file and compare it with
                             the committed one (numbers to 1e-12 relative, so a
                             different Pinocchio build passes, a different model
                             does not)
  golden.py save-model PATH  write the Pinocchio model with saveToText, for the
                             C++ benchmark

Needs the `pin` and `numpy` packages.
"""

import json
import math
import pathlib
import sys
import tempfile
import tomllib

import numpy as np
import pinocchio as pin

ROOT = pathlib.Path(__file__).resolve().parents[2]
URDF = "config/robot/iiwa14.urdf"
ROBOT_CONFIG = "config/robot/iiwa14-softhand.toml"
GOLDEN = pathlib.Path(__file__).resolve().parent / "iiwa14_golden.json"
SEED = 20250807
SAMPLES = 200
CHECK_TOLERANCE = 1e-12


def robot_config():
    with open(ROOT / ROBOT_CONFIG, "rb") as f:
        return tomllib.load(f)


def build_model():
    """The Pinocchio model with a `tcp` frame, and the config it was built from."""
    cfg = robot_config()
    model = pin.buildModelFromUrdf(str(ROOT / URDF))
    model.gravity.linear = np.array(cfg["gravity"], dtype=float)
    flange_id = model.getFrameId(cfg["flange_link"])
    flange = model.frames[flange_id]
    palm = cfg["tool"]["flange_from_palm"]
    flange_from_tcp = pin.SE3(pin.rpy.rpyToMatrix(*palm.get("rpy", [0.0, 0.0, 0.0])), np.array(palm["xyz"]))
    model.addFrame(
        pin.Frame("tcp", flange.parentJoint, flange_id, flange.placement * flange_from_tcp, pin.FrameType.OP_FRAME)
    )
    return model, cfg


def rounded(x):
    """Fifteen significant digits: far below the 1e-9 the test asks for, and the
    file stays the same when regenerated on another machine."""
    if isinstance(x, np.ndarray):
        return [rounded(v) for v in x]
    return float(f"{float(x):.15g}")


def pose(placement):
    return {"translation": rounded(placement.translation), "rotation": rounded(placement.rotation)}


def generate():
    model, cfg = build_model()
    data = model.createData()
    flange_id = model.getFrameId(cfg["flange_link"])
    tcp_id = model.getFrameId("tcp")
    rng = np.random.default_rng(SEED)
    lower, upper = model.lowerPositionLimit, model.upperPositionLimit
    samples = []
    for _ in range(SAMPLES):
        # Rounded before use, so the file's q and q̇ are exactly the evaluated ones.
        q = np.array(rounded(rng.uniform(lower, upper)))
        qd = np.array(rounded(rng.uniform(-model.velocityLimit, model.velocityLimit)))
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data, q)
        jacobian = pin.getFrameJacobian(model, data, tcp_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        # crba fills the upper triangle only.
        m = pin.crba(model, data, q).copy()
        m = np.triu(m) + np.triu(m, 1).T
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        nle = pin.nonLinearEffects(model, data, q, qd).copy()
        samples.append(
            {
                "q": rounded(q),
                "qd": rounded(qd),
                "flange": pose(data.oMf[flange_id]),
                "tcp": pose(data.oMf[tcp_id]),
                "jacobian_tcp": rounded(jacobian),
                "mass_matrix": rounded(m),
                "gravity": rounded(g),
                "coriolis": rounded(nle - g),
            }
        )
    palm = cfg["tool"]["flange_from_palm"]
    header = {
        "about": "Pinocchio reference values for common/tests/pinocchio.rs; regenerate with tools/pinocchio/golden.py",
        "pinocchio_version": pin.__version__,
        "seed": SEED,
        "urdf": URDF,
        "flange_link": cfg["flange_link"],
        "flange_from_tcp": {"xyz": palm["xyz"], "rpy": palm.get("rpy", [0.0, 0.0, 0.0])},
        "gravity": rounded(model.gravity.linear),
    }
    return header, samples


def write(path, header, samples):
    # One sample per line keeps diffs readable.
    body = ",\n".join(json.dumps(s, separators=(",", ":")) for s in samples)
    head = json.dumps(header, indent=1)[:-2]
    path.write_text(f'{head},\n "samples": [\n{body}\n]\n}}\n')


def numbers_agree(a, b, where):
    if isinstance(b, dict):
        if set(a) != set(b):
            return [f"{where}: keys differ"]
        return [e for k in b for e in numbers_agree(a[k], b[k], f"{where}.{k}")]
    if isinstance(b, list):
        if not isinstance(a, list) or len(a) != len(b):
            return [f"{where}: lengths differ"]
        return [e for i, (x, y) in enumerate(zip(a, b)) for e in numbers_agree(x, y, f"{where}[{i}]")]
    if isinstance(b, float) and isinstance(a, (int, float)):
        if math.isfinite(a) and abs(a - b) <= CHECK_TOLERANCE * max(1.0, abs(b)):
            return []
        return [f"{where}: {a} != {b}"]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def check():
    header, samples = generate()
    with tempfile.TemporaryDirectory() as tmp:
        fresh = pathlib.Path(tmp) / GOLDEN.name
        write(fresh, header, samples)
        regenerated = json.loads(fresh.read_text())
    committed = json.loads(GOLDEN.read_text())
    for doc in (regenerated, committed):
        doc.pop("pinocchio_version")
    errors = numbers_agree(regenerated, committed, "golden")
    if errors:
        print(f"{GOLDEN.name} does not match Pinocchio {pin.__version__}:", file=sys.stderr)
        for e in errors[:20]:
            print(f"  {e}", file=sys.stderr)
        if len(errors) > 20:
            print(f"  … and {len(errors) - 20} more", file=sys.stderr)
        return 1
    print(f"{GOLDEN.name}: {len(samples)} samples match Pinocchio {pin.__version__}")
    return 0


def main(argv):
    if argv[1:] == ["generate"]:
        write(GOLDEN, *generate())
        print(f"wrote {GOLDEN}")
        return 0
    if argv[1:] == ["check"]:
        return check()
    if len(argv) == 3 and argv[1] == "save-model":
        build_model()[0].saveToText(argv[2])
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))
