"""The robot registry: robots as data (URDF source, actuated joints, base and flange frames, colours).

Registry names: ``ur3``, ``ur5``, ``ur10``, ``panda`` (example-robot-data) and ``iiwa`` (KUKA LBR iiwa 14 R820
from pybullet's ``pybullet_data``). Any other robot comes as a user URDF (``user_robot_spec``).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError

RGB = tuple[float, float, float]


@dataclass(frozen=True)
class RobotSpec:
    """One robot as armsight sees it.

    ``joints`` are the actuated joints in label order; ``base_frame`` is the URDF's root link; ``flange_frame``
    the tool flange. ``locked_joints`` (e.g. the panda's fingers) are held at a fixed value and are not
    labelled. ``colors`` are display colours (RGB 0..1) for overlays: one per joint, and the base.
    """

    name: str
    urdf: Path
    package_dirs: tuple[Path, ...]
    joints: tuple[str, ...]
    base_frame: str
    flange_frame: str
    locked_joints: dict[str, float] = field(default_factory=dict)
    link_color: RGB = (0.7, 0.7, 0.7)
    accent_color: RGB = (0.3, 0.4, 0.6)
    description: str = ""
    # (link-name prefix, RGB 0..1) for visual meshes whose files carry no colour of their own
    mesh_colors: tuple[tuple[str, RGB], ...] = ()

    @property
    def dof(self) -> int:
        return len(self.joints)


def example_robot_data_share() -> Path:
    """The ``share`` folder whose ``example-robot-data/robots`` holds the URDFs (Pinocchio's package dir)."""
    import example_robot_data

    robots = os.path.normpath(example_robot_data.getModelPath("ur_description/urdf/ur5_robot.urdf"))
    return Path(robots).parent.parent


def _erd(name: str, rel: str, joints: tuple[str, ...], flange: str, **kw) -> RobotSpec:
    share = example_robot_data_share()
    urdf = share / "example-robot-data" / "robots" / rel
    return RobotSpec(name, urdf, (share,), joints, urdf_root_link(urdf), flange, **kw)


_UR_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
              "wrist_3_joint")


def _ur(n: str) -> RobotSpec:
    return _erd(n, f"ur_description/urdf/{n}_robot.urdf", _UR_JOINTS, "tool0",
                link_color=(0.75, 0.76, 0.78), accent_color=(0.35, 0.45, 0.6),
                description=f"Universal Robots {n.upper()} (6 joints)")


def _panda() -> RobotSpec:
    return _erd("panda", "panda_description/urdf/panda.urdf", tuple(f"panda_joint{i}" for i in range(1, 8)),
                "panda_link8", locked_joints={"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02},
                link_color=(0.95, 0.95, 0.95), accent_color=(0.1, 0.1, 0.1),
                description="Franka Emika Panda (7 arm joints; fingers locked half open)")


def _iiwa() -> RobotSpec:
    import pybullet_data

    folder = Path(pybullet_data.getDataPath()) / "kuka_iiwa"
    urdf = folder / "model.urdf"
    return RobotSpec("iiwa", urdf, (folder,), tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8)),
                     urdf_root_link(urdf), "lbr_iiwa_link_7", link_color=(0.92, 0.92, 0.9),
                     accent_color=(1.0, 0.45, 0.0), description="KUKA LBR iiwa 14 R820 (7 joints)",
                     mesh_colors=tuple((f"lbr_iiwa_link_{i}", (0.93, 0.93, 0.91)) for i in range(1, 7))
                     + (("lbr_iiwa_link_0", (0.25, 0.25, 0.27)), ("lbr_iiwa_link_7", (0.95, 0.45, 0.05))))


_REGISTRY = {"ur3": lambda: _ur("ur3"), "ur5": lambda: _ur("ur5"), "ur10": lambda: _ur("ur10"),
             "panda": _panda, "iiwa": _iiwa}


def registry_names() -> list[str]:
    return list(_REGISTRY)


def robot_spec(name: str) -> RobotSpec:
    """The registry entry ``name``; InputError listing the valid names if unknown."""
    if name not in _REGISTRY:
        raise InputError(f"unknown robot '{name}'; valid: {', '.join(_REGISTRY)} (or a user URDF)")
    return _REGISTRY[name]()


def urdf_root_link(urdf: Path) -> str:
    """Name of the URDF's root link (the link that is no joint's child)."""
    try:
        tree = ET.parse(urdf)
    except (ET.ParseError, OSError) as exc:
        raise InputError(f"cannot read URDF: {exc}", path=urdf) from None
    links = [link.get("name") for link in tree.getroot().findall("link")]
    children = {j.find("child").get("link") for j in tree.getroot().findall("joint") if j.find("child") is not None}
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise InputError(f"URDF has {len(roots)} root links, expected 1", path=urdf)
    return roots[0]


def urdf_actuated_joints(urdf: Path) -> tuple[str, ...]:
    """Non-fixed, non-mimic joints of a URDF in file order."""
    root = ET.parse(urdf).getroot()
    return tuple(j.get("name") for j in root.findall("joint")
                 if j.get("type") not in ("fixed", "floating", "planar") and j.find("mimic") is None)


def user_robot_spec(urdf: str | Path, package_dirs: list[str | Path] | None = None, flange: str | None = None,
                    name: str | None = None, base_dir: Path | None = None) -> RobotSpec:
    """A RobotSpec for a user URDF; relative paths resolve against ``base_dir`` (the session folder)."""
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    urdf_path = Path(urdf) if Path(urdf).is_absolute() else base_dir / urdf
    if not urdf_path.is_file():
        raise InputError("URDF file not found", path=urdf_path)
    dirs = tuple((Path(d) if Path(d).is_absolute() else base_dir / d) for d in (package_dirs or [urdf_path.parent]))
    joints = urdf_actuated_joints(urdf_path)
    if not joints:
        raise InputError("URDF has no actuated joints", path=urdf_path)
    root = ET.parse(urdf_path).getroot()
    links = [link.get("name") for link in root.findall("link")]
    if flange is None:
        flange = links[-1]
    elif flange not in links + [j.get("name") for j in root.findall("joint")]:
        raise InputError(f"flange frame '{flange}' is not a link of the URDF", path=urdf_path)
    return RobotSpec(name or urdf_path.stem, urdf_path, dirs, joints, urdf_root_link(urdf_path), flange,
                     description=f"user URDF {urdf_path.name}")


def resolve_robot(value: object, base_dir: Path | None = None) -> RobotSpec:
    """A session.json ``robot`` value (registry name or URDF object) as a RobotSpec."""
    if isinstance(value, str):
        return robot_spec(value)
    if isinstance(value, dict):
        if "urdf" not in value:
            raise ValueError("'robot' object needs a 'urdf' key")
        return user_robot_spec(value["urdf"], value.get("package_dirs"), value.get("flange"), value.get("name"),
                               base_dir)
    raise ValueError(f"'robot' must be a registry name ({', '.join(_REGISTRY)}) or a URDF object")
