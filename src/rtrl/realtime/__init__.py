"""The real-time runtime: the loop of Def. 3 of the paper on a virtual or a wall clock.

Pieces (docs/realtime.md): clocks (:mod:`~rtrl.realtime.clock`), worlds
(:mod:`~rtrl.realtime.world`: a stepped Gymnasium env, a self-moving simulator), the actor
computing back to back (:mod:`~rtrl.realtime.actor`) and the loop with its late rules
(:mod:`~rtrl.realtime.loop`), telemetry and its plot (:mod:`~rtrl.realtime.telemetry`,
:mod:`~rtrl.realtime.plot`), learning beside the loop (:mod:`~rtrl.realtime.learner`,
:mod:`~rtrl.realtime.acting`) and training while acting, ``rtrl train --clock``
(:mod:`~rtrl.realtime.live`). It uses public pieces of the layers above only; nothing in
``rtrl.training`` imports it.
"""

from rtrl.realtime.actor import Decision, ThreadActor, VirtualActor
from rtrl.realtime.clock import Clock, VirtualClock, WallClock
from rtrl.realtime.loop import LATE_RULES, LoopConfig, RealTimeLoop, Step, Timing
from rtrl.realtime.world import Reading, SelfMovingWorld, SteppedWorld, World

__all__ = [
    "LATE_RULES",
    "Clock",
    "Decision",
    "LoopConfig",
    "Reading",
    "RealTimeLoop",
    "SelfMovingWorld",
    "Step",
    "SteppedWorld",
    "ThreadActor",
    "Timing",
    "VirtualActor",
    "VirtualClock",
    "WallClock",
    "World",
]
