"""``--version`` and ``--help``: flags grouped by component, one metavar and default style."""

from __future__ import annotations

import itertools
import re

import rtrl
from tests.cli_runner import run_rtrl


def test_version() -> None:
    result = run_rtrl("--version")
    assert result.returncode == 0
    assert result.stdout == f"rtrl {rtrl.__version__}\n"


def flag_help(help_text: str) -> dict[str, str]:
    """``--flag METAVAR`` -> its help, from an argparse help page (one entry per flag)."""
    entries: dict[str, str] = {}
    flag = None
    for line in help_text.splitlines():
        match = re.match(r"  (--[\w-]+)(?:, --[\w-]+)?( .*?)?(?:  +(.*))?$", line)
        if match:
            flag = match.group(1)
            entries[flag] = f"{match.group(2) or ''}\t{match.group(3) or ''}"
        elif flag and line.startswith("    "):
            entries[flag] += " " + line.strip()
        else:
            flag = None
    return entries


def test_train_help_groups_the_flags_by_component() -> None:
    text = run_rtrl("train", "sac", "--help").stdout
    sections = ["run:", "env (", "agent (SACConfig", "training ("]
    positions = [text.index("\n" + s) for s in sections]
    assert positions == sorted(positions)
    env, agent, training = (text[a:b] for a, b in itertools.pairwise([*positions[1:], len(text)]))
    for section, present, absent in [
        (env, "--env ID", "--lr"),
        (agent, "--lr X", "--steps"),
        (training, "--steps N", "--batch-size"),
    ]:
        assert present in section
        assert absent not in section


def test_metavars_are_upper_case_words_and_every_default_is_shown_alike() -> None:
    for args in (["train", "sac", "--help"], ["train", "rtac", "--help"], ["eval", "--help"]):
        entries = flag_help(run_rtrl(*args).stdout)
        assert len(entries) >= 5
        for flag, entry in entries.items():
            metavar, help_text = entry.split("\t")
            if flag == "--help":
                continue
            words = metavar.replace("[", "").replace("]", "").replace("...", "").split()
            for word in words:  # N, X, ID, PATH, N|none, {policy,uniform}
                assert re.fullmatch(r"[A-Z_]+(\|none)?|\{[\w,-]+\}", word), (flag, metavar)
            if flag != "--json":
                assert re.search(r"\[default: [^]]+\]$", help_text), (flag, help_text)
    sac = flag_help(run_rtrl("train", "sac", "--help").stdout)
    assert sac["--hidden-sizes"].split("\t")[0] == " N [N ...]"
    assert sac["--hidden-sizes"].endswith("[default: 256 256]")
    assert sac["--real-time"].endswith("[default: --real-time]")
    assert sac["--env-kwargs"].startswith(" JSON|none\t")


def test_train_help_shows_both_forms_and_where_the_flags_are() -> None:
    text = run_rtrl("train", "--help").stdout
    assert "rtrl train AGENT [--preset NAME] [FLAG ...]" in text
    assert "rtrl train --resume RUN_DIR [--steps N] [--threads N] [--device DEVICE]" in text
    assert "rtrl train AGENT --help lists its flags" in text


def test_eval_help_documents_its_episode_seeds() -> None:
    text = " ".join(run_rtrl("eval", "--help").stdout.split())
    assert 'derive_seed(derive_seed(SEED, "rtrl-eval"), "eval", 0, i)' in text
    assert "not those of the evaluations during training" in text
    assert "--threads N" in text
    assert "--device DEVICE" in text
