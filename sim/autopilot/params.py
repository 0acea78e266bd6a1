"""Parameters: the measured ArduCopter defaults, PARAM_REQUEST_READ / LIST and PARAM_SET."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.autopilot.config import AutopilotConfig, AutopilotError

if TYPE_CHECKING:
    from sim.autopilot.vehicle import Out
    from sim.autopilot.vehicle import Vehicle as _Base
else:
    _Base = object

# MAV_PARAM_TYPE
P_INT8, P_INT16, P_INT32, P_REAL32 = 2, 4, 6, 9


def default_params(cfg: AutopilotConfig) -> dict[str, tuple[float, int]]:
    """Name -> (value, MAV_PARAM_TYPE), the measured defaults where measured."""
    lim = cfg.limits
    p: dict[str, tuple[float, int]] = {
        "DISARM_DELAY": (10.0, P_INT8),
        "FENCE_ENABLE": (1.0 if cfg.fence is not None else 0.0, P_INT8),
        "FENCE_MARGIN": (2.0, P_REAL32),
        "FS_GCS_ENABLE": (0.0, P_INT8),
        "FS_GCS_TIMEOUT": (5.0, P_REAL32),
        "FS_OPTIONS": (16.0, P_INT32),
        "GUID_OPTIONS": (0.0, P_INT32),
        "GUID_TIMEOUT": (3.0, P_REAL32),
        "LAND_ALT_LOW": (1000.0, P_INT16),
        "LAND_SPEED": (50.0, P_INT16),
        "LAND_SPEED_HIGH": (0.0, P_INT16),
        "MAV_GCS_SYSID": (255.0, P_INT16),
        "MAV_OPTIONS": (0.0, P_INT16),
        "MAV_SYSID": (float(cfg.sysid), P_INT16),
        "PILOT_SPEED_UP": (250.0, P_INT16),
        "RTL_ALT": (1500.0, P_INT32),
        "SIM_SPEEDUP": (float(cfg.speedup), P_REAL32),
        "STAT_RUNTIME": (0.0, P_INT32),
        "WPNAV_ACCEL": (round(lim.accel_max_mps2 * 100.0, 3), P_REAL32),
        "WPNAV_ACCEL_Z": (100.0, P_REAL32),
        "WPNAV_SPEED": (round(lim.v_max_mps * 100.0, 3), P_REAL32),
        "WPNAV_SPEED_DN": (150.0, P_REAL32),
        "WPNAV_SPEED_UP": (round(lim.climb_rate_mps * 100.0, 3), P_REAL32),
    }
    for name, value in cfg.params:
        if name not in p:
            raise AutopilotError(f"--param {name}: unknown parameter (known: {', '.join(sorted(p))})",
                                 "--param", name)
        p[name] = (float(value), p[name][1])
    return p


def _cast(value: float, ptype: int) -> float:
    return float(value) if ptype == P_REAL32 else float(int(round(value)))


def param_value_message(params: dict[str, tuple[float, int]], name: str, index: int = 65535) -> Any:
    """PARAM_VALUE of ``name`` (index 65535 for a read by name, as measured)."""
    value, ptype = params[name]
    return mavlink.MAVLink_param_value_message(param_id=name.encode(), param_value=value, param_type=ptype,
                                               param_count=len(params), param_index=index)


class ParamService(_Base):
    """PARAM_REQUEST_READ (by name: index 65535; unknown name: no reply), _LIST and PARAM_SET."""

    def _on_param_request_read(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        names = sorted(self.params)
        pid = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
        pid = pid.rstrip("\x00")
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                return [(link, self.param_value(names[msg.param_index], msg.param_index))]
            return []
        if pid in self.params:
            return [(link, self.param_value(pid))]  # param_index 65535 (measured)
        return []  # unknown name: no reply (measured)

    def _on_param_request_list(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        return [(link, self.param_value(n, i)) for i, n in enumerate(sorted(self.params))]

    def _on_param_set(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        pid = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
        pid = pid.rstrip("\x00")
        if pid not in self.params or not math.isfinite(msg.param_value):
            return []
        ptype = self.params[pid][1]
        self.params[pid] = (_cast(msg.param_value, ptype), ptype)
        return [(None, self.param_value(pid))]
