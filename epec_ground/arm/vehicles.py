"""Arms by name or file: the MER flight IDD calibrations (MER1 Opportunity, MER2 Spirit) and
any other 5-DOF DH arm from a YAML file (schema ``epec-arm/1``).

Flight values: ``../shared/oracle/README.md`` (standard DH, ``theta_i = q_i``, twists exactly
+-pi/2, base translation with identity rotation, tool frames MI, RAT, MB, APXS, TURRET).

Assumptions (not published with the calibration, chosen here and configurable):

* Joint limits (rad), commanded angles: J1 azimuth [-1.75, 1.75], J2 elevation [-2.0, 1.6],
  J3 elbow [-2.9, 2.9], J4 wrist [-3.1, 3.1], J5 turret [-3.4, 3.4]. They hold the
  stowed/raised poses seen in real labels and let both elbow and wrist branches reach the
  workspace in front of the rover.
* Sag model: link masses 0.35, 0.75, 0.65, 0.25 and 2.0 kg (turret with its four tools),
  4 kg in all; centres of mass at the middle of each link, the turret's on the joint 5 axis
  at the turret centre (frame 5 origin). Joint stiffnesses 1000, 833, 667, 333, 333 N m/rad:
  a first sizing of 3000, 2500, 2000, 1000, 1000 N m/rad (2.5 mm droop at full reach) scaled
  by the one factor (1/3) that brings the APXS position computed from the encoder angles of
  the Opportunity sol-4000 label onto the flight software's own estimate in the same label
  (``IDD_COORDINATE_SYSTEM`` APXS_FRAME, which includes its sag model). At full horizontal
  reach under Mars gravity the MB then droops 7.4 mm. See README "Arm kinematics".
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Annotated

import numpy as np
import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from epec_ground.arm.dh import MARS_GRAVITY_MPS2, N_JOINTS, Arm, Tool
from epec_ground.base.errors import ConfigError
from epec_ground.base.fileio import read_bounded
from epec_ground.base.yamlio import MAX_YAML_BYTES, first_validation_problem, load_yaml

HALF_PI = np.pi / 2.0

MER_TOOLS = {
    "MI": Tool(0.1306, 0.0),
    "RAT": Tool(0.1636, 1.570796),
    "MB": Tool(0.1301, 3.3161),
    "APXS": Tool(0.1293, 4.7124),
    "TURRET": Tool(0.0, 0.0),
}

#: The MER instrument placement requirement (paper §1: "the 1 cm requirement imposed on
#: MER"): the default limit of the stated 95 % placement radius on MER1 and MER2.
MER_PLACEMENT_REQUIREMENT_M = 0.01

MER_JOINT_LIMITS_RAD = np.array(
    [[-1.75, 1.75], [-2.0, 1.6], [-2.9, 2.9], [-3.1, 3.1], [-3.4, 3.4]]
)
MER_LINK_MASS_KG = np.array([0.35, 0.75, 0.65, 0.25, 2.0])
MER_JOINT_STIFFNESS_NM_PER_RAD = np.array([3000.0, 2500.0, 2000.0, 1000.0, 1000.0]) / 3.0

_MER_CALIBRATION = {
    # vehicle: (a_m, d_m, base translation in the rover frame)
    "MER1": (
        [0.062443, 0.353552, 0.330349, 0.0, 0.0],
        [0.048494, 0.0, 0.0, -0.098924, -0.077131],
        [0.562450, -0.159900, -0.186540],
    ),
    "MER2": (
        [0.063869, 0.352648, 0.329735, 0.0, 0.0],
        [0.048089, 0.0, 0.0, -0.100183, -0.077359],
        [0.562580, -0.160080, -0.186070],
    ),
}
_MER_NAMES = {"MER1": "Opportunity IDD", "MER2": "Spirit IDD"}
#: The vehicles with a flight arm built in (``load_arm(name)``); any other needs a YAML arm.
MER_VEHICLES = tuple(_MER_CALIBRATION)
_ALIASES = {"MER1": "MER1", "MER-B": "MER1", "OPPORTUNITY": "MER1", "MER2": "MER2",
            "MER-A": "MER2", "SPIRIT": "MER2"}


def mer_arm(vehicle: str) -> Arm:
    """The flight IDD of ``MER1`` (Opportunity) or ``MER2`` (Spirit)."""
    key = _ALIASES.get(str(vehicle).upper())
    if key is None:
        raise ConfigError(f"unknown MER vehicle {vehicle!r} (MER1 = Opportunity, MER2 = Spirit)")
    a_m, d_m, base_m = _MER_CALIBRATION[key]
    base = np.eye(4)
    base[:3, 3] = base_m
    com = np.array(
        [[-a_m[0] / 2, 0.0, 0.0], [-a_m[1] / 2, 0.0, 0.0], [-a_m[2] / 2, 0.0, 0.0],
         [0.0, d_m[3] / 2, 0.0], [0.0, 0.0, 0.0]]
    )
    return Arm(
        name=_MER_NAMES[key],
        vehicle=key,
        a_m=a_m,
        d_m=d_m,
        alpha_rad=[HALF_PI, 0.0, 0.0, -HALF_PI, HALF_PI],
        theta_offset_rad=np.zeros(N_JOINTS),
        rover_T_base=base,
        tools=MER_TOOLS,
        joint_limits_rad=MER_JOINT_LIMITS_RAD,
        link_mass_kg=MER_LINK_MASS_KG,
        link_com_m=com,
        joint_stiffness_nm_per_rad=MER_JOINT_STIFFNESS_NM_PER_RAD,
        gravity_mps2=MARS_GRAVITY_MPS2,
        placement_requirement_m=MER_PLACEMENT_REQUIREMENT_M,
    )


# ---------------------------------------------------------------------------- YAML arms
def _angle(value):
    """Accept numbers or the exact strings ``pi``, ``-pi/2``, ``+pi/2``, ``2*pi`` ..."""
    if isinstance(value, str):
        text = value.replace(" ", "").lower()
        sign = -1.0 if text.startswith("-") else 1.0
        text = text.lstrip("+-")
        factor, _, rest = text.rpartition("*")
        num, _, den = rest.partition("/")
        if num != "pi":
            raise ValueError(f"angle {value!r}: use a number or a form like -pi/2, 2*pi")
        try:
            return sign * float(factor or 1.0) * np.pi / float(den or 1.0)
        except ValueError as err:
            raise ValueError(f"angle {value!r}: use a number or a form like -pi/2") from err
    return value


Angle = Annotated[float, BeforeValidator(_angle)]
Vec5 = Annotated[list[float], Field(min_length=N_JOINTS, max_length=N_JOINTS)]
Angle5 = Annotated[list[Angle], Field(min_length=N_JOINTS, max_length=N_JOINTS)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _DH(_Model):
    a_m: Vec5
    d_m: Vec5
    alpha_rad: Angle5
    theta_offset_rad: Angle5 = [0.0] * N_JOINTS


class _Base(_Model):
    translation_m: Vec3 = [0.0, 0.0, 0.0]
    rotation: Annotated[list[Vec3], Field(min_length=3, max_length=3)] = [
        [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


class _Tool(_Model):
    length_m: float
    angle_rad: Angle = 0.0


class _Sag(_Model):
    link_mass_kg: Vec5 = [0.0] * N_JOINTS
    link_com_m: Annotated[list[Vec3], Field(min_length=N_JOINTS, max_length=N_JOINTS)] = [
        [0.0, 0.0, 0.0]] * N_JOINTS
    joint_stiffness_nm_per_rad: Vec5 = [float("inf")] * N_JOINTS
    gravity_mps2: float = MARS_GRAVITY_MPS2


class _ArmFile(_Model):
    schema_: str = Field(alias="schema")
    name: str
    vehicle: str = "LAB"
    dh: _DH
    base: _Base = _Base()
    tools: dict[str, _Tool] = Field(min_length=1)
    joint_limits_rad: Annotated[
        list[Annotated[list[Angle], Field(min_length=2, max_length=2)]],
        Field(min_length=N_JOINTS, max_length=N_JOINTS),
    ]
    sag: _Sag = _Sag()
    #: the vehicle's placement requirement (default limit of the stated 95 % radius)
    placement_requirement_m: float | None = Field(None, gt=0.0, le=1.0)


def arm_from_mapping(data: Mapping, source: str = "<mapping>") -> Arm:
    """An :class:`Arm` from a mapping with the ``epec-arm/1`` keys (see ``fixtures/arms``)."""
    try:
        spec = _ArmFile.model_validate(dict(data))
    except ValidationError as err:
        where, msg = first_validation_problem(err, model=_ArmFile)
        raise ConfigError(f"arm file: {where}: {msg}", path=source) from None
    if spec.schema_ != "epec-arm/1":
        raise ConfigError(f"arm file: schema must be 'epec-arm/1', got {spec.schema_!r}",
                          path=source)
    base = np.eye(4)
    base[:3, :3] = spec.base.rotation
    base[:3, 3] = spec.base.translation_m
    try:
        return Arm(
            name=spec.name,
            vehicle=spec.vehicle,
            a_m=spec.dh.a_m,
            d_m=spec.dh.d_m,
            alpha_rad=spec.dh.alpha_rad,
            theta_offset_rad=spec.dh.theta_offset_rad,
            rover_T_base=base,
            tools={k: Tool(t.length_m, t.angle_rad) for k, t in spec.tools.items()},
            joint_limits_rad=spec.joint_limits_rad,
            link_mass_kg=spec.sag.link_mass_kg,
            link_com_m=spec.sag.link_com_m,
            joint_stiffness_nm_per_rad=spec.sag.joint_stiffness_nm_per_rad,
            gravity_mps2=spec.sag.gravity_mps2,
            placement_requirement_m=spec.placement_requirement_m,
        )
    except ConfigError as err:
        raise ConfigError(f"arm file: {err.reason}", path=source) from None


def load_arm(source) -> Arm:
    """An arm by vehicle name (``MER1``/Opportunity, ``MER2``/Spirit), YAML path or mapping.

    Parameters
    ----------
    source : str, path, mapping or Arm
        A vehicle name (case-insensitive; the flight calibration of its IDD), an
        ``epec-arm/1`` YAML file, the same mapping, or an :class:`Arm` (returned as is).

    Returns
    -------
    Arm
        The 5-DOF arm with its D-H parameters, joint limits and tool frames.

    Raises
    ------
    ConfigError
        Naming the file and the reason (unknown vehicle, unreadable or invalid YAML).

    References
    ----------
    Bajracharya et al. 2007, §1 and §3: the MER Instrument Deployment Device, whose
    kinematic model gives the fiducial's kinematic position.

    Examples
    --------
    >>> from epec_ground.arm import load_arm
    >>> arm = load_arm("MER1")
    >>> arm.vehicle, arm.name, arm.tool_names
    ('MER1', 'Opportunity IDD', ('MI', 'RAT', 'MB', 'APXS', 'TURRET'))
    """
    if isinstance(source, Arm):
        return source
    if isinstance(source, Mapping):
        return arm_from_mapping(source)
    text = str(source)
    if text.upper() in _ALIASES:
        return mer_arm(text)
    path = Path(text)
    if not path.is_file():
        raise ConfigError(
            f"unknown arm {text!r}: not a vehicle (MER1, MER2) and no such YAML file", path=path
        )
    raw = read_bounded(path, max_bytes=MAX_YAML_BYTES, what="arm file", error=ConfigError)
    try:
        data = load_yaml(raw.decode("utf-8"))
    except (UnicodeDecodeError, yaml.YAMLError) as err:
        reason = str(err).splitlines()[0]
        raise ConfigError(f"arm file cannot be read: {reason}", path=path) from None
    if not isinstance(data, Mapping):
        raise ConfigError("arm file must hold a mapping (schema: epec-arm/1)", path=path)
    return arm_from_mapping(data, source=str(path))
