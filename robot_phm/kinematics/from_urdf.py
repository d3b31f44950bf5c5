"""Read any serial arm's chain from its URDF: pinocchio parses it, the chain becomes a RobotModel.

A robot spec is `FILE.urdf` (root link to the only leaf), `FILE.urdf:tip_link` or
`FILE.urdf:base_link:tip_link`. The joints on the path from the base link to the tip link must be
revolute (or continuous); fixed joints fold into the neighbouring constant transforms. Each joint's
frame is turned so that its axis is z (RobotModel's convention): origins[j] then carries the
URDF's joint placement between the two axis alignments, so forward kinematics equals pinocchio's
at the tip link (tested).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .robots import RobotModel, split_urdf_spec

_REVOLUTE = {"JointModelRX": (1.0, 0, 0), "JointModelRY": (0, 1.0, 0), "JointModelRZ": (0, 0, 1.0),
             "JointModelRUBX": (1.0, 0, 0), "JointModelRUBY": (0, 1.0, 0),
             "JointModelRUBZ": (0, 0, 1.0)}
_UNALIGNED = ("JointModelRevoluteUnaligned", "JointModelRevoluteUnboundedUnaligned")


class URDFError(ValueError):
    """A URDF that cannot be an arm's chain; the message names the file and what is wrong."""


def split_spec(spec: str) -> tuple[Path, str | None, str | None]:
    """Return (file, base_link or None, tip_link or None) of `FILE.urdf[:base_link]:tip_link`."""
    file, rest = split_urdf_spec(spec)
    path = Path(file)
    names = [n for n in rest.split(":")[1:]] if rest else []
    if rest and not rest.startswith(":") or len(names) > 2 or any(not n for n in names):
        raise URDFError(f"robot {spec!r}: write FILE.urdf, FILE.urdf:tip_link or "
                        "FILE.urdf:base_link:tip_link")
    if len(names) == 2:
        return path, names[0], names[1]
    return path, None, names[0] if names else None


def rotation_onto_z(axis) -> np.ndarray:
    """Return a rotation R (3, 3) with R e_z = axis (unit): the frame in which the axis is z."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    z = np.array([0.0, 0.0, 1.0])
    c = float(axis @ z)
    if c > 1 - 1e-15:
        return np.eye(3)
    if c < -1 + 1e-15:
        return np.diag([1.0, -1.0, -1.0])           # half a turn about x
    v = np.cross(z, axis)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def _homogeneous(rotation: np.ndarray, translation=None) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    if translation is not None:
        out[:3, 3] = translation
    return out


def _tree(text: str, where: str):
    """Return (links, {child: (joint name, type, parent)}) from the URDF's XML, or a URDFError."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise URDFError(f"{where}: not valid XML ({exc})") from None
    if root.tag != "robot":
        raise URDFError(f"{where}: the root element is <{root.tag}>, a URDF's is <robot>")
    links = [link.get("name") for link in root.findall("link")]
    parent_of = {}
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            raise URDFError(f"{where}: joint {joint.get('name')!r} needs a <parent> and a <child>")
        parent_of[child.get("link")] = (joint.get("name"), joint.get("type"), parent.get("link"))
    if not links:
        raise URDFError(f"{where}: no <link> elements")
    return links, parent_of, root.get("name") or Path(where).stem


def _ends(links, parent_of, base: str | None, tip: str | None, where: str) -> tuple[str, str]:
    roots = [n for n in links if n not in parent_of]
    parents = {p for _, _, p in parent_of.values()}
    leaves = [n for n in links if n not in parents]
    for label, name in (("base link", base), ("tip link", tip)):
        if name is not None and name not in links:
            raise URDFError(f"{where}: {label} {name!r} is not a link of this URDF; its links: "
                            f"{', '.join(links)}")
    if base is None:
        base = roots[0]
    if tip is None:
        if len(leaves) != 1:
            raise URDFError(f"{where}: {len(leaves)} leaf links ({', '.join(leaves)}); name the "
                            f"tip: {where}:TIP_LINK")
        tip = leaves[0]
    return base, tip


def _path(parent_of, base: str, tip: str, where: str) -> list[tuple[str, str]]:
    """Return the joints (name, type) from base to tip, in order, or a URDFError."""
    out, link = [], tip
    while link != base:
        if link not in parent_of:
            raise URDFError(f"{where}: tip link {tip!r} does not hang below base link {base!r}")
        name, kind, link = parent_of[link]
        out.append((name, kind))
    out.reverse()
    moving = [(n, k) for n, k in out if k != "fixed"]
    bad = [(n, k) for n, k in moving if k not in ("revolute", "continuous")]
    if bad:
        raise URDFError(f"{where}: joint {bad[0][0]!r} between {base!r} and {tip!r} is "
                        f"{bad[0][1]}; robot_phm models revolute joints only")
    if not moving:
        raise URDFError(f"{where}: the path from {base!r} to {tip!r} has only fixed joints; "
                        "an arm needs revolute joints")
    return moving


def robot_from_urdf(text: str, *, base_link: str | None = None, tip_link: str | None = None,
                    where: str = "URDF", prefix: str = "", source: str = "") -> RobotModel:
    """Return the RobotModel of the chain base_link -> tip_link of a URDF document `text`."""
    import pinocchio as pin

    links, parent_of, name = _tree(text, where)
    base_link, tip_link = _ends(links, parent_of, base_link, tip_link, where)
    chain = _path(parent_of, base_link, tip_link, where)
    try:
        model = pin.buildModelFromXML(text)
    except (RuntimeError, ValueError) as exc:
        raise URDFError(f"{where}: pinocchio cannot read it ({exc})") from None
    base_frame = model.frames[model.getFrameId(base_link, pin.BODY)]
    tip_frame = model.frames[model.getFrameId(tip_link, pin.BODY)]
    ids = [model.getJointId(n) for n, _ in chain]
    if base_frame.parentJoint != 0:
        raise URDFError(f"{where}: base link {base_link!r} moves with joint "
                        f"{model.names[base_frame.parentJoint]!r}; name a link fixed to the root")
    placements, axes, lower, upper, speed, masses = [], [], [], [], [], []
    for (joint_name, kind), jid in zip(chain, ids):
        joint = model.joints[jid]
        short = joint.shortname()
        if short in _REVOLUTE:
            axis = np.array(_REVOLUTE[short])
        elif short in _UNALIGNED:
            axis = np.asarray(joint.extract().axis, dtype=float)
        else:
            raise URDFError(f"{where}: joint {joint_name!r} is a {short} in pinocchio; "
                            "robot_phm models revolute joints only")
        placements.append(model.jointPlacements[jid].homogeneous)
        axes.append(axis)
        if kind == "continuous":
            lo, hi = -2 * np.pi, 2 * np.pi
        else:
            lo = float(model.lowerPositionLimit[joint.idx_q])
            hi = float(model.upperPositionLimit[joint.idx_q])
        if not lo < hi:
            raise URDFError(f"{where}: joint {joint_name!r} has limits [{lo:g}, {hi:g}] rad; "
                            "a revolute joint needs lower < upper")
        v = float(model.velocityLimit[joint.idx_v])
        if not v > 0 or not np.isfinite(v):
            raise URDFError(f"{where}: joint {joint_name!r} has no velocity limit (rad/s) in its "
                            "<limit>; the loop's timing needs one")
        lower.append(lo)
        upper.append(hi)
        speed.append(v)
        masses.append(float(model.inertias[jid].mass))
    for (joint_name, _), jid, prev in zip(chain[1:], ids[1:], ids[:-1]):
        if model.parents[jid] != prev:
            raise URDFError(f"{where}: joint {joint_name!r} does not follow "
                            f"{model.names[prev]!r} in pinocchio's tree")
    align = [_homogeneous(rotation_onto_z(a)) for a in axes]
    origins = [np.linalg.inv(base_frame.placement.homogeneous) @ placements[0] @ align[0]]
    for j in range(1, len(chain)):
        origins.append(np.linalg.inv(align[j - 1]) @ placements[j] @ align[j])
    origins.append(np.linalg.inv(align[-1]) @ tip_frame.placement.homogeneous)
    return RobotModel(
        name=name, origins=np.array(origins),
        joint_names=tuple(prefix + n for n, _ in chain),
        lower=np.array(lower), upper=np.array(upper), max_speed=np.array(speed),
        link_radius=0.05, link_masses=tuple(masses), source=source or where, urdf=text,
        base_link=base_link, tip_link=tip_link, root_from_base=base_frame.placement.homogeneous)


def load_urdf_spec(spec: str, *, prefix: str = "") -> RobotModel:
    """Return the RobotModel of a robot spec `FILE.urdf[:base_link]:tip_link` (see module)."""
    path, base, tip = split_spec(spec)
    if not path.is_file():
        shipped = Path(__file__).resolve().parents[2] / "config" / "robots" / path.name
        if not path.is_absolute() and len(path.parts) == 1 and shipped.is_file():
            path = shipped
        else:
            raise URDFError(f"robot {spec!r}: no such file {path}")
    text = path.read_text(encoding="utf-8")
    return robot_from_urdf(text, base_link=base, tip_link=tip, where=str(path), prefix=prefix,
                           source=str(spec))
