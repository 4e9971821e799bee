"""``rtrl/Driving-v0``: the paper's driving task (§5.3) on Gymnasium's CarRacing-v3.

The paper drives a car in the Avenue simulator from one grayscale image plus the car's
speed, with continuous steering and gas-brake; an episode ends when the car leaves the
road. Avenue cannot be installed, CarRacing (``pip install "rtrl[driving]"``: Box2D and
pygame-ce wheels) is the closest task that can. :class:`Driving` turns it into that task:

* **Observation** ``{"image": uint8 (H, W), "velocity": float32 (1,)}``. The image is
  CarRacing's own 96 × 96 RGB frame (``state_pixels``, never an upscaled or private
  render) with the dashboard strip (its bottom 12 rows: speed, ABS and steering bars)
  cropped off, 84 × 96 by default, in grayscale ``0.299 R + 0.587 G + 0.114 B`` rounded
  half up (ITU-R BT.601 luma), optionally resized bilinearly to ``size``. The velocity is the
  car body's forward speed, ``hull.linearVelocity`` projected on its heading (Box2D
  units per second; negative only if the car slides backwards: CarRacing has no reverse
  gear), read from the simulator, not the pixels.
* **Action** ``(steering, gas-brake)`` in ``[-1, 1]²``: steering as CarRacing's first
  control; gas-brake ``g`` becomes gas ``max(g, 0)`` and brake ``max(−g, 0)``, so the car
  never brakes and accelerates at once (the paper's two controls on CarRacing's three).
* **Termination**: CarRacing's own (lap completed; leaving the playfield, −100) and, as
  in the paper, leaving the road: all four wheels without contact with a road tile for
  ``off_road_steps`` consecutive steps (default 25, half a second at CarRacing's 50 FPS;
  ``info["off_road"]`` is then true). ``None`` turns the rule off.
* **Reward**: CarRacing's progress reward, ``1000/N`` for each of the track's ``N`` tiles
  on its first visit and −0.1 per frame. Tiles are visited at the rate the car advances
  along the road, so its sum over an episode is the distance covered along the road
  (first pass) minus the time taken: the discrete counterpart of the paper's reward, the
  velocity along the road.
* **The first 50 frames** (one second) CarRacing zooms the camera in from far away: the
  images differ, the car does not. ``skip_zoom=True`` steps through them with no control
  at reset (their rewards, −0.1 each, are not returned), so every observation is at the
  final zoom.

Example:
    >>> import gymnasium as gym
    >>> import rtrl.envs  # registers rtrl/Driving-v0
    >>> env = gym.make("rtrl/Driving-v0", size=(64, 64))
    >>> obs, info = env.reset(seed=0)
    >>> obs["image"].shape, obs["image"].dtype, obs["velocity"].dtype
    ((64, 64), dtype('uint8'), dtype('float32'))
    >>> env.close()
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

DRIVING_ID = "rtrl/Driving-v0"
#: Rows of CarRacing's 96 × 96 frame above its dashboard strip (the bottom 12 rows).
ROAD_ROWS = 84
#: CarRacing's frames per second (its ``FPS``); the zoom-in lasts one second.
ZOOM_FRAMES = 50
#: ITU-R BT.601 luma weights of R, G, B, in thousandths.
LUMA_PER_MILLE = np.array([299, 587, 114], dtype=np.int32)


def grayscale(frame: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB → ``(H, W)`` uint8 luma ``0.299 R + 0.587 G + 0.114 B``,
    rounded half up, in exact integer arithmetic."""
    weighted = frame.astype(np.int32) @ LUMA_PER_MILLE
    return ((weighted + 500) // 1000).astype(np.uint8)


def _axis_weights(source: int, target: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bilinear sampling of ``target`` pixel centres over ``source`` ones: (low, high, weight)."""
    centres = (np.arange(target, dtype=np.float64) + 0.5) * source / target - 0.5
    centres = np.clip(centres, 0.0, source - 1.0)
    low = np.floor(centres).astype(np.intp)
    high = np.minimum(low + 1, source - 1)
    return low, high, (centres - low).astype(np.float32)


def resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of a ``(H, W)`` uint8 image to ``size = (h, w)`` (pixel centres aligned)."""
    if image.shape == size:
        return image
    rows_lo, rows_hi, rows_w = _axis_weights(image.shape[0], size[0])
    cols_lo, cols_hi, cols_w = _axis_weights(image.shape[1], size[1])
    x = image.astype(np.float32)
    x = x[rows_lo] * (1.0 - rows_w[:, None]) + x[rows_hi] * rows_w[:, None]
    x = x[:, cols_lo] * (1.0 - cols_w) + x[:, cols_hi] * cols_w
    return np.rint(x).astype(np.uint8)


def _check_size(size: Any) -> tuple[int, int] | None:
    if size is None:
        return None
    try:
        h, w = (int(v) for v in size)
        if h < 1 or w < 1 or [h, w] != list(size):
            raise ValueError
    except (TypeError, ValueError):
        raise ValueError(f"size must be two positive ints (height, width), got {size!r}") from None
    return h, w


class Driving(gym.Wrapper[dict[str, np.ndarray], np.ndarray, Any, Any]):
    """CarRacing as the paper's driving task (see the module docstring).

    Args:
        env: a continuous-control ``CarRacing`` env (``continuous=True``).
        size: ``(height, width)`` of the image; ``None`` keeps the 84 × 96 crop.
        off_road_steps: consecutive steps with no wheel on the road that end an episode
            (``terminated``); ``None`` never ends one for that.
        skip_zoom: step through the first second's zoom-in at reset.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        size: tuple[int, int] | None = None,
        off_road_steps: int | None = 25,
        skip_zoom: bool = False,
    ) -> None:
        super().__init__(env)
        if not getattr(env.unwrapped, "continuous", False):
            raise ValueError("Driving needs CarRacing with continuous=True")
        if off_road_steps is not None and (
            isinstance(off_road_steps, bool) or not isinstance(off_road_steps, int)
        ):
            raise ValueError(
                f"off_road_steps must be a positive int or None, got {off_road_steps!r}"
            )
        if off_road_steps is not None and off_road_steps < 1:
            raise ValueError(
                f"off_road_steps must be a positive int or None, got {off_road_steps!r}"
            )
        self.size = _check_size(size)
        self.off_road_steps = off_road_steps
        self.skip_zoom = bool(skip_zoom)
        shape = self.size or (ROAD_ROWS, int(env.observation_space.shape[1]))  # type: ignore[index]
        self.observation_space: spaces.Space[Any] = spaces.Dict(
            {
                "image": spaces.Box(0, 255, shape, np.uint8),
                "velocity": spaces.Box(-np.inf, np.inf, (1,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._off_road = 0

    def controls(self, action: np.ndarray) -> np.ndarray:
        """``(steering, gas-brake)`` → CarRacing's ``(steering, gas, brake)``, float64."""
        steer, pedal = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return np.array([steer, max(pedal, 0.0), max(-pedal, 0.0)])

    def observation(self, frame: np.ndarray) -> dict[str, np.ndarray]:
        """The observation for CarRacing's RGB ``frame`` and the car's current state."""
        image = grayscale(frame[:ROAD_ROWS])
        if self.size is not None:
            image = resize(image, self.size)
        hull = self.env.unwrapped.car.hull  # type: ignore[attr-defined]
        heading = hull.GetWorldVector((0.0, 1.0))
        velocity = hull.linearVelocity
        forward = velocity[0] * heading[0] + velocity[1] * heading[1]
        return {"image": image, "velocity": np.array([forward], dtype=np.float32)}

    def on_road(self) -> bool:
        """Whether any wheel touches a road tile now."""
        return any(wheel.tiles for wheel in self.env.unwrapped.car.wheels)  # type: ignore[attr-defined]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        frame: Any
        frame, info = self.env.reset(seed=seed, options=options)
        if self.skip_zoom:
            idle = np.zeros(3)
            for _ in range(ZOOM_FRAMES):
                frame, *_ = self.env.step(idle)
        self._off_road = 0
        return self.observation(frame), info

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], SupportsFloat, bool, bool, dict[str, Any]]:
        frame: Any
        frame, reward, terminated, truncated, info = self.env.step(self.controls(action))
        self._off_road = 0 if self.on_road() else self._off_road + 1
        if self.off_road_steps is not None and self._off_road >= self.off_road_steps:
            terminated = True
            info = {**info, "off_road": True}
        return self.observation(frame), reward, terminated, truncated, info


def make_driving(
    size: tuple[int, int] | None = None,
    off_road_steps: int | None = 25,
    skip_zoom: bool = False,
    domain_randomize: bool = False,
    lap_complete_percent: float = 0.95,
    render_mode: str | None = None,
) -> Driving:
    """The entry point of ``rtrl/Driving-v0`` (its kwargs are the ``--env-kwargs``).

    Args:
        size: ``[height, width]`` of the image, e.g. ``[64, 64]``; default the 84 × 96 crop.
        off_road_steps: steps off the road that end an episode; ``None``: never.
        skip_zoom: skip CarRacing's one-second zoom-in at reset.
        domain_randomize: CarRacing's randomised colours per episode.
        lap_complete_percent: share of the tiles that completes a lap (CarRacing's).
        render_mode: CarRacing's (``None``, ``"rgb_array"``, ``"human"``).

    Raises:
        gymnasium.error.DependencyNotInstalled: without Box2D (``pip install "rtrl[driving]"``).
    """
    try:
        from gymnasium.envs.box2d.car_racing import CarRacing
    except (ImportError, gym.error.DependencyNotInstalled) as error:
        raise gym.error.DependencyNotInstalled(
            f"{DRIVING_ID} needs Box2D: pip install 'rtrl[driving]' ({error})"
        ) from None
    car_racing = CarRacing(
        render_mode=render_mode,
        lap_complete_percent=lap_complete_percent,
        domain_randomize=domain_randomize,
        continuous=True,
    )
    return Driving(car_racing, size=size, off_road_steps=off_road_steps, skip_zoom=skip_zoom)


def register() -> None:
    """Register ``rtrl/Driving-v0`` with Gymnasium (once; CarRacing's 1 000-step limit)."""
    if DRIVING_ID not in gym.registry:
        gym.register(DRIVING_ID, entry_point=f"{__name__}:make_driving", max_episode_steps=1000)
