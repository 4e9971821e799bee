"""Named sweeps: one per figure of the paper, ``paper-all`` for its whole grid, scaled-down
``small-*`` variants for one machine and ``tiny`` for tests (docs/sweeps.md, "Presets").

This registry is separate from ``rtrl train --preset``'s (:mod:`rtrl.experiments.presets`).
The paper's figures (Ramstedt & Pal 2019, §5 and appendix A) use the MuJoCo v2 tasks; these
presets use Gymnasium's v5 versions of the same six.
"""

from __future__ import annotations

from rtrl.experiments.presets import DRIVING_ENV, DRIVING_NETS, DRIVING_TRAIN
from rtrl.experiments.sweep import Setting, Sweep

SAC_E = Setting("sac-e", "sac", real_time=False)
SAC_RTMDP = Setting("sac-rtmdp", "sac")
RTAC = Setting("rtac", "rtac")
RTAC_SEPARATE = Setting("rtac-separate", "rtac", overrides={"separate": True})
SAC_E_NO_POPART = Setting("sac-e-no-popart", "sac", real_time=False, overrides={"pop_art": False})
RTAC_NO_POPART = Setting("rtac-no-popart", "rtac", overrides={"pop_art": False})
RTAC_BETA_01 = Setting("rtac-beta-0.1", "rtac", overrides={"beta": 0.1})
RTAC_BETA_04 = Setting("rtac-beta-0.4", "rtac", overrides={"beta": 0.4})

PAPER_ENVS = ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5", "Humanoid-v5", "Reacher-v5")
#: The paper's protocol: a deterministic test every 20 000 steps over whole episodes until
#: at least 100 000 test steps. The replay buffer is dropped from a finished run's
#: checkpoint: 384 full buffers would fill a disk.
PAPER_TRAIN = {"eval_every": 20_000, "eval_steps": 100_000, "drop_buffer": True}
SMALL_ENVS = ("Pendulum-v1", "HalfCheetah-v5", "Hopper-v5")
SMALL_STEPS = 50_000
SMALL_TRAIN = {
    "start_training": 10_000,
    "eval_every": 5_000,
    "eval_episodes": 10,
    "buffer_capacity": SMALL_STEPS,  # holds every transition: the same as 1M, sized smaller
    "drop_buffer": True,
}

#: Figure -> (title, settings, seeds as in the figure's caption; 4 for both ablations).
FIGURES: dict[str, tuple[str, tuple[Setting, ...], int]] = {
    "fig1": ("SAC in E vs SAC in RTMDP(E)", (SAC_E, SAC_RTMDP), 8),
    "fig2": ("RTAC, RTAC separate, SAC in RTMDP(E)", (RTAC, RTAC_SEPARATE, SAC_RTMDP), 8),
    "fig3": ("RTAC (real time) vs SAC in E", (RTAC, SAC_E), 8),
    "fig4": ("SAC in E with and without output normalisation", (SAC_E, SAC_E_NO_POPART), 8),
    "fig5": ("RTAC with and without output normalisation", (RTAC, RTAC_NO_POPART), 4),
    "fig6": (
        "RTAC actor-loss weight β 0.1, 0.2 (default), 0.4",
        (RTAC_BETA_01, RTAC, RTAC_BETA_04),
        4,
    ),
}


#: The driving figure (§5.3): SAC in E (with the previous action in its observation),
#: SAC in RTMDP(E) and RTAC, the paper's conv nets and driving hyperparameters, 4 seeds.
_DRIVING = {**DRIVING_NETS, "previous_action": DRIVING_ENV.previous_action}
DRIVING_SETTINGS = (
    Setting("sac-e", "sac", real_time=False, overrides=_DRIVING),
    Setting("sac-rtmdp", "sac", overrides=_DRIVING),
    Setting("rtac", "rtac", overrides=_DRIVING),
)
DRIVING_SWEEP_TRAIN = {
    "buffer_capacity": DRIVING_TRAIN.buffer_capacity,
    "eval_every": DRIVING_TRAIN.eval_every,
    "eval_episodes": DRIVING_TRAIN.eval_episodes,
    "checkpoint_every": DRIVING_TRAIN.checkpoint_every,
    "drop_buffer": True,
}


def union(figures: list[tuple[Setting, ...]]) -> tuple[Setting, ...]:
    """Every distinct setting, first occurrence first; one label is one definition."""
    settings: dict[str, Setting] = {}
    for setting in (s for figure in figures for s in figure):
        if settings.setdefault(setting.label, setting) != setting:
            raise ValueError(f"two definitions of setting {setting.label!r}")
    return tuple(settings.values())


ALL_SETTINGS = union([settings for _, settings, _ in FIGURES.values()])


def _presets() -> list[Sweep]:
    def paper(name: str, title: str, settings: tuple[Setting, ...], seeds: int) -> Sweep:
        description = f"{title}: 6 MuJoCo tasks, {seeds} seeds, 1M steps"
        seed_range = tuple(range(seeds))
        return Sweep(name, description, settings, PAPER_ENVS, seed_range, 1_000_000, PAPER_TRAIN)

    def small(name: str, title: str, settings: tuple[Setting, ...]) -> Sweep:
        description = f"{title}: 3 envs, 3 seeds, 50 000 steps"
        return Sweep(name, description, settings, SMALL_ENVS, (0, 1, 2), SMALL_STEPS, SMALL_TRAIN)

    tiny_nets = {"hidden_sizes": (32, 32), "batch_size": 32}
    tiny_train = {
        "start_training": 100,
        "eval_every": 100,
        "eval_episodes": 1,
        "log_every": 50,
        "checkpoint_every": 100,
        "buffer_capacity": 300,
    }
    return [
        *(paper(f"paper-{fig}", *figure) for fig, figure in FIGURES.items()),
        paper("paper-all", "the whole paper grid, every figure's settings", ALL_SETTINGS, 8),
        *(small(f"small-{fig}", title, settings) for fig, (title, settings, _) in FIGURES.items()),
        small("small-all", "every figure's settings on one machine", ALL_SETTINGS),
        Sweep(
            "driving",
            "driving from pixels: SAC in E, SAC in RTMDP(E), RTAC, 4 seeds, 1M steps (GPU work)",
            DRIVING_SETTINGS,
            (DRIVING_ENV.id,),
            (0, 1, 2, 3),
            DRIVING_TRAIN.steps,
            DRIVING_SWEEP_TRAIN,
        ),
        Sweep(
            "tiny",
            "2 settings × 2 seeds × 300 steps of Pendulum-v1, 32-wide networks (tests, smoke)",
            (
                Setting("rtac", "rtac", overrides=tiny_nets),
                Setting("sac-e", "sac", real_time=False, overrides=tiny_nets),
            ),
            ("Pendulum-v1",),
            (0, 1),
            300,
            tiny_train,
        ),
    ]


#: Sweep presets by name (``rtrl sweep NAME``).
SWEEP_PRESETS: dict[str, Sweep] = {sweep.name: sweep for sweep in _presets()}
