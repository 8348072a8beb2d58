"""Let the pybullet hand sleep through the phases in which the object cannot reach it.

Stepping the hand's 24 position drives costs ~85 % of a contact-free step. Before each
phase of a grasp test (the settle, each direction) `SimWorld` asks whether any hand
point lies within `FAR_MARGIN` plus a bound on the object's travel in that phase; if
none does, the hand cannot be touched during the phase and sleeps through it: the same
result (a contact would wake it anyway), a sixth of the cost.

`HandSleepMixin` holds that logic as methods of `SimWorld`, which mixes it in.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from effgrasp.sim.object_body import ObjectBody
from effgrasp.sim.protocol import SimProtocol

__all__ = ["HandSleepMixin"]


class HandSleepMixin:
    """The hand-sleeping methods of `SimWorld`.

    The class it is mixed into provides `client` (a `BoundClient`), `pb` (pybullet),
    `protocol`, `hand` and `_object` (body ids), `_shapes` and `_key` (the registered
    object in the world) and `_com()`. `_slept` records whether the hand slept since
    it was (re)loaded; `_step_travel` is set from `_hand_step_travel()`.
    """

    client: Any
    pb: Any
    protocol: SimProtocol
    hand: int
    _object: int | None
    _key: str | None
    _shapes: dict[str, tuple[int, ObjectBody]]
    _slept: bool
    _step_travel: float
    _com: Callable[[], tuple[np.ndarray, float]]

    #: Clearance (m) kept on top of the object's possible travel before the hand may
    #: sleep through a phase (covers rotation of the object and contact margins).
    FAR_MARGIN = 0.03
    #: Bound (m) on how far a hand link moves in one step: the drives move a joint by at
    #: most gain x its target offset per step, i.e. a fingertip by ~1.5 mm ("depth":
    #: 0.05 rad x gain 0.3 x 10 cm lever) or ~1 mm ("torque": 0.2 rad x gain 0.05);
    #: `_step_travel` raises it for larger angles or gains.
    HAND_STEP_TRAVEL = 0.01
    #: Longest lever (m) from a finger joint to a point of its finger (LFJ4 and THJ4 to
    #: the finger tips are ~13 cm).
    FINGER_LEVER = 0.15

    def _hand_step_travel(self) -> float:
        """Bound (m) on a hand link's travel in one step under this protocol's grip."""
        offset = (
            self.protocol.grip_angle
            if self.protocol.grip == "torque"
            else self.protocol.squeeze_max_angle
        )
        return max(
            self.HAND_STEP_TRAVEL,
            1.2 * offset * self.protocol.joint_position_gain * self.FINGER_LEVER,
        )

    def _reach(self, steps: int, forced: bool) -> float:
        """Upper bound on how far the object can travel in a phase of `steps` steps, m.

        Under a force of a = force_density / density per unit mass and damping -c v, a
        body starting at speed v0 travels at most a T / c + v0 / c in time T (without
        damping: v0 T + a T^2 / 2). Bullet's multibody damping adds a quadratic term,
        which only shortens the travel.
        """
        pr = self.protocol
        _, v0 = self._com()
        a = pr.force_density / pr.object_density if forced else 0.0
        t = steps * pr.dt
        c = pr.linear_damping
        return (a * t + v0) / c if c > 0 else v0 * t + 0.5 * a * t * t

    def _sleep_hand_if_far(self, steps: int, forced: bool) -> None:
        """Put the hand to sleep for a phase in which the object cannot reach it.

        Stepping the 24 position drives costs ~85 % of a contact-free step. With no hand
        point within `FAR_MARGIN` + the object's possible travel (`_reach`), the hand
        cannot be touched during the phase, and its sleeping changes nothing but the
        cost (a contact would wake it anyway).
        """
        margin = self.FAR_MARGIN + self._reach(steps, forced)
        self._set_sleep(not self._within(margin))

    def _within(self, margin: float) -> bool:
        """Whether some hand point lies within `margin` of the object.

        A held object answers from the contact manifold that the last collision pass
        left (a list read, ~100x cheaper than `getClosestPoints`' distance queries over
        every nearby link pair): a contact point at distance d proves the answer when
        d plus how far both bodies can have moved since that pass (one step: the
        object's speed times dt, plus `HAND_STEP_TRAVEL`) is still under `margin`.
        Otherwise the exact query decides.
        """
        c, pr = self.client, self.protocol
        contacts = c.getContactPoints(self.hand, self._object)
        if contacts:
            lin, ang = c.getBaseVelocity(self._object)
            radius = self._shapes[self._key][1].radius
            travel = (np.linalg.norm(lin) + np.linalg.norm(ang) * radius) * pr.dt + self._step_travel
            if min(pt[8] for pt in contacts) + travel < margin:
                return True
        return bool(c.getClosestPoints(self.hand, self._object, distance=margin))

    def _set_sleep(self, sleep: bool) -> None:
        """Let the hand sleep (`sleep`) or wake it and keep it awake."""
        # Set every time (no cached state): Bullet may wake the hand by itself.
        self._slept = self._slept or sleep
        pb = self.pb
        mode = (
            pb.ACTIVATION_STATE_ENABLE_SLEEPING
            if sleep
            else pb.ACTIVATION_STATE_DISABLE_SLEEPING
        )
        self.client.changeDynamics(self.hand, -1, activationState=mode)
        state = pb.ACTIVATION_STATE_SLEEP if sleep else pb.ACTIVATION_STATE_WAKE_UP
        self.client.changeDynamics(self.hand, -1, activationState=state)
