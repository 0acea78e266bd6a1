"""Single-point track initiation.

Every detection left unassigned by the associator starts a new track at the
measured position with zero velocity. The velocity is unknown but bounded by the
targets' known maximum speed ``v_max`` (paper, Section II), so its standard
deviation is ``v_max`` on each axis; the position covariance is the detection's
``sigma^2 I``. Position and velocity start uncorrelated::

    x0 = [z_x, z_y, 0, 0],    P0 = diag(sigma^2, sigma^2, v_max^2, v_max^2)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fusion.base import FusionConfigError, Initiator, Measurement, Track, track_status

__all__ = ["SinglePointInitiator"]


class SinglePointInitiator(Initiator):
    """One tentative track per unassociated detection.

    Parameters
    ----------
    v_max_mps : float
        Maximum target speed; the initial velocity standard deviation per axis.
    min_sigma_m : float
        Floor on the detection standard deviation.
    """

    def __init__(self, v_max_mps: float, min_sigma_m: float = 1e-3) -> None:
        if not v_max_mps > 0.0:
            raise FusionConfigError(f"v_max_mps: expected > 0, got {v_max_mps}", name="v_max_mps", value=v_max_mps)
        self.v_max_mps = float(v_max_mps)
        self.min_sigma_m = float(min_sigma_m)

    def initiate(self, measurements: Sequence[Measurement], track_ids: Sequence[int],
                 k: int) -> list[Track]:
        """Return one new track per measurement, ``track_ids[i]`` for ``measurements[i]``.

        The status follows Defs. 4-5 with one contributing sensor (so 'full' only if ``k <= 1``).
        """
        if len(track_ids) != len(measurements):
            raise FusionConfigError("initiate: need exactly one track id per measurement", name="track_ids")
        v2 = self.v_max_mps**2
        tracks = []
        for m, tid in zip(measurements, track_ids, strict=True):
            s2 = max(m.sigma_m, self.min_sigma_m) ** 2
            tracks.append(Track(
                track_id=int(tid),
                x=np.array([m.x_m, m.y_m, 0.0, 0.0]),
                P=np.diag([s2, s2, v2, v2]),
                t_s=m.t_s,
                born_t_s=m.t_s,
                last_update_t_s=m.t_s,
                n_updates=1,
                sensors=frozenset((m.sensor_id,)),
                status=track_status(1, k),
            ))
        return tracks
