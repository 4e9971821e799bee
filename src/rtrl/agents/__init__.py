"""Agents: Soft Actor-Critic (baseline) and Real-Time Actor-Critic (paper §4)."""

from __future__ import annotations

from rtrl.agents.base import Agent

__all__ = ["Agent"]
