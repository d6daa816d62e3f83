"""A repository that keeps the latest packet of every agent (seed ch. 4, Table 4.1; ch. 5,
Table 5.1).

The cloud-supported formation (ch. 4) and circumnavigation (ch. 5) controllers share one
pattern: on each access an agent uploads a packet about itself (time, state estimate,
applied control, time of its next access) that overwrites its previous one, and downloads
the latest packets of the agents it listens to. The repository therefore holds ``N``
packets whatever the mission length. The payload is opaque here (a dict); each planner
decides what it carries.

The chapter 7 coverage repository (:mod:`planner.cloud.repository`) is a different protocol (it
merges per-landmark contributions) and is not this class.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["PacketAccess", "PacketRepository"]


@dataclass(frozen=True)
class PacketAccess:
    """One served access."""

    t: float
    """Simulated time of the access, s."""
    agent: int
    """Id of the accessing agent."""
    reason: str = ""
    """Why the access happened (planner-specific: "sigma", "omega", "rule_B", ...)."""


@dataclass
class PacketRepository:
    """Latest packet per agent plus an access log.

    ``n_agents`` slots; :meth:`access` is the only way agents touch it, so a networked
    implementation only needs the same method.
    """

    n_agents: int
    """Number of agents (slots)."""
    packets: list[Any] = field(default_factory=list)
    """Latest packet of each agent (``None`` until its first upload)."""
    access_log: list[PacketAccess] = field(default_factory=list)
    """Every access served so far, in service order."""

    def __post_init__(self) -> None:
        if self.n_agents < 1:
            raise ValueError(f"n_agents: must be >= 1, got {self.n_agents}")
        if not self.packets:
            self.packets = [None] * self.n_agents

    def download(self, neighbours) -> list[Any]:
        """Latest packets of ``neighbours`` (ids), without logging an access."""
        return [self.packets[j] for j in neighbours]

    def upload(self, agent: int, packet: Any) -> None:
        """Overwrite the packet of ``agent`` (used to seed the repository at t = 0)."""
        self.packets[agent] = packet

    def access(self, agent: int, t: float, packet: Any, *, reason: str = "") -> None:
        """Record an access of ``agent`` at ``t`` that uploads ``packet``."""
        if not 0 <= agent < self.n_agents:
            raise ValueError(f"agent: id {agent} out of range 0..{self.n_agents - 1}")
        self.packets[agent] = packet
        self.access_log.append(PacketAccess(t=float(t), agent=int(agent), reason=reason))

    def access_times(self, agent: int) -> list[float]:
        """Times of the accesses of ``agent``, in order."""
        return [a.t for a in self.access_log if a.agent == agent]
