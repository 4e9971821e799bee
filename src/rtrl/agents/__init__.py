"""Agents: Soft Actor-Critic (baseline) and Real-Time Actor-Critic (paper §4)."""

from __future__ import annotations

from rtrl.agents.base import Agent
from rtrl.agents.rtac import RTAC, RTACConfig
from rtrl.agents.sac import SAC, SACConfig

__all__ = ["RTAC", "SAC", "Agent", "RTACConfig", "SACConfig"]
