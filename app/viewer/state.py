"""What the viewer knows about one plan, independent of any drawing library.

:class:`PlanState` folds the progress events of a plan (the payload documented in
:mod:`planner.plan`, as carried by ``GET /api/plans/{id}/events``) into arrays the scene
and the plots draw: landmark coverage, UAV poses, decimated trails, cloud accesses, the
time series of the thesis plots, and a record of frames for the replay slider. Every
mutation bumps a per-aspect version counter so that the renderer sends only what changed.

All coordinates are kept relative to a local ``origin`` in float32 (the browser works in
float32; structures hundreds of metres from the origin would otherwise jitter).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from app.wire import COVERAGE_KEY, FINAL_STATES, OWNER_KEY, decode_coverage, decode_owner

__all__ = [
    "PlanState",
    "coverage_colors",
    "owner_colors",
    "agent_palette",
    "camera_wxyz",
    "TERMINAL_STATES",
]

TERMINAL_STATES = FINAL_STATES

# Coverage colour ramp: red (unseen) -> yellow (partly) -> green (done).
_RED = np.array([215, 38, 38], dtype=np.float32)
_YELLOW = np.array([245, 200, 30], dtype=np.float32)
_GREEN = np.array([30, 170, 70], dtype=np.float32)

_PALETTE = np.array(
    [
        [31, 119, 180],
        [255, 127, 14],
        [148, 103, 189],
        [23, 190, 207],
        [227, 119, 194],
        [140, 86, 75],
        [188, 189, 34],
        [127, 127, 127],
        [44, 160, 44],
        [214, 39, 40],
    ],
    dtype=np.uint8,
)


def agent_palette(n: int) -> np.ndarray:
    """``(n, 3) uint8`` distinct colours, one per UAV (cycled beyond ten)."""
    return _PALETTE[np.arange(n) % len(_PALETTE)]


def coverage_colors(coverage: np.ndarray) -> np.ndarray:
    """``coverage: (M,) float`` in [0, 1] (fraction of the required coverage C*) ->
    ``(M, 3) uint8``: red at 0, yellow at 0.5, green at 1 (done), linear in between."""
    c = np.clip(np.nan_to_num(np.asarray(coverage, dtype=np.float32), nan=0.0), 0.0, 1.0)[:, None]
    lo = _RED + (_YELLOW - _RED) * np.minimum(c, 0.5) * 2.0
    out = np.where(c <= 0.5, lo, _YELLOW + (_GREEN - _YELLOW) * (c - 0.5) * 2.0)
    # A landmark that is done must read as done, not "almost": snap to full green.
    out = np.where(c >= 1.0 - 1e-6, _GREEN, out)
    return out.astype(np.uint8)


def owner_colors(owner: np.ndarray, n_agents: int) -> np.ndarray:
    """``owner: (M,) int`` agent index per landmark (-1 = nobody) -> ``(M, 3) uint8`` in the
    owner's palette colour (grey for nobody)."""
    owner = np.asarray(owner, dtype=np.int64)
    pal = agent_palette(max(n_agents, int(owner.max(initial=-1)) + 1, 1))
    out = np.full((len(owner), 3), 160, dtype=np.uint8)
    ok = owner >= 0
    out[ok] = pal[owner[ok]]
    return out


def camera_wxyz(n: np.ndarray) -> np.ndarray:
    """``n: (N, 3)`` camera axes -> ``(N, 4)`` quaternions (w, x, y, z) of the OpenCV camera
    frame (+z forward along n, +x right, +y down, horizon level) that viser frustums use."""
    from scipy.spatial.transform import Rotation

    f = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    f = f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)
    up = np.where(np.abs(f[:, 2:3]) > 0.999, np.array([[0.0, 1.0, 0.0]]), np.array([[0.0, 0.0, 1.0]]))
    right = np.cross(f, up)
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    down = np.cross(f, right)
    rot = np.stack([right, down, f], axis=2)  # columns = camera axes in the world
    xyzw = Rotation.from_matrix(rot).as_quat()
    return xyzw[:, [3, 0, 1, 2]]


@dataclass
class _Frame:
    t: float
    p: np.ndarray  # (N, 3) float32, local frame
    n: np.ndarray  # (N, 3) float32


@dataclass
class PlanState:
    """Cumulated view of one plan. Thread-safe: the stream follower calls :meth:`apply`,
    the renderer reads under :attr:`lock`.

    ``q: (M, 3) float32`` landmark positions relative to ``origin`` (may be set after the
    first events arrive: coverage is kept until positions are known).
    """

    plan_id: str = ""
    planner: str = ""
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q: np.ndarray | None = None
    n_agents: int = 0
    trail_step: float = 0.5
    """Minimum motion (m) before a new trail point is kept (decimation)."""
    max_frames: int = 20_000
    """Replay frames kept; beyond that every other frame is dropped (time resolution halves)."""
    max_snapshots: int = 400
    """Landmark-coverage snapshots kept for replay (uint8 each)."""

    lock: threading.RLock = field(default_factory=threading.RLock, repr=False)
    status: str = "idle"
    t: float = 0.0
    coverage_fraction: float = 0.0
    coverage: np.ndarray | None = None
    owner: np.ndarray | None = None
    p: np.ndarray | None = None
    n: np.ndarray | None = None
    modes: list = field(default_factory=list)
    trails: list = field(default_factory=list)
    path_length: np.ndarray = field(default_factory=lambda: np.zeros(0))
    accesses: list = field(default_factory=list)
    """(t, agent, reason) of every cloud access seen."""
    access_wall: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Wall-clock time of each UAV's latest access (drives the flash)."""
    series: dict = field(default_factory=lambda: {"t": [], "E_cloud": [], "E_true": [], "coverage": []})
    gamma_per_agent: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    snapshots: list = field(default_factory=list)
    """(t, uint8 (M,) coverage*255 or int16 owners) for replay."""
    result: dict | None = None
    missions: dict | None = None
    """Final missions: {"paths": [(K,3) float32 per UAV], "photos": (P,3), "waypoints": (W,3)}."""
    events_seen: int = 0
    versions: dict = field(
        default_factory=lambda: dict(
            coverage=0, agents=0, trails=0, history=0, accesses=0, status=0, missions=0, landmarks=0
        )
    )

    # ------------------------------------------------------------------ setup

    def set_landmarks(self, q: np.ndarray) -> None:
        """``q: (M, 3) float`` landmark positions in the structure frame."""
        with self.lock:
            self.q = (np.asarray(q, dtype=np.float64) - self.origin).astype(np.float32)
            if self.coverage is not None and len(self.coverage) != len(self.q):
                self.coverage = None
            self._bump("landmarks", "coverage")

    def local(self, x) -> np.ndarray:
        """Structure-frame positions -> float32 positions relative to :attr:`origin`."""
        return (np.asarray(x, dtype=np.float64).reshape(-1, 3) - self.origin).astype(np.float32)

    def _bump(self, *names: str) -> None:
        for name in names:
            self.versions[name] += 1

    def _ensure_agents(self, n: int) -> None:
        if n == self.n_agents and self.p is not None:
            return
        self.n_agents = n
        self.p = np.zeros((n, 3), np.float32)
        self.n = np.tile(np.array([[1.0, 0.0, 0.0]], np.float32), (n, 1))
        self.modes = ["" for _ in range(n)]
        self.trails = [[] for _ in range(n)]
        self.path_length = np.zeros(n)
        self.access_wall = np.full(n, -np.inf)
        self.gamma_per_agent = [[] for _ in range(n)]

    # ------------------------------------------------------------------ events

    def apply(self, event: dict) -> None:
        """Fold one progress event into the state (unknown keys are ignored)."""
        ev = event
        with self.lock:
            self.events_seen += 1
            if self.status in ("idle", "queued", "loading"):
                self.status = "running"
                self._bump("status")
            if "t" in ev and ev["t"] is not None:
                self.t = float(ev["t"])
            if ev.get("coverage_fraction") is not None:
                self.coverage_fraction = float(ev["coverage_fraction"])
            agents = ev.get("agents") or []
            if agents:
                self._apply_agents(agents)
            self._apply_accesses(ev.get("cloud_accesses") or [])
            self._apply_landmarks(ev)
            s = self.series
            s["t"].append(self.t)
            s["E_cloud"].append(_num(ev.get("E_cloud")))
            s["E_true"].append(_num(ev.get("E_true")))
            s["coverage"].append(self.coverage_fraction)
            gpa = ev.get("gamma_per_agent")
            if gpa is None and agents and any("gamma" in a for a in agents):
                gpa = [a.get("gamma") for a in agents]
            if gpa is not None and self.gamma_per_agent:
                for i, g in enumerate(list(gpa)[: self.n_agents]):
                    self.gamma_per_agent[i].append(_num(g))
            self._bump("history")

    def _apply_agents(self, agents: list) -> None:
        n = len(agents)
        self._ensure_agents(n)
        p = self.local([a.get("p", (0, 0, 0)) for a in agents])
        d = np.asarray([a.get("n", (1, 0, 0)) for a in agents], dtype=np.float32).reshape(n, 3)
        moved = np.linalg.norm(p - self.p, axis=1)
        first = not self.frames
        if not first:
            self.path_length += moved
        self.p, self.n = p, d
        self.modes = [str(a.get("mode", "")) for a in agents]
        grew = False
        for i in range(n):
            tr = self.trails[i]
            if not tr or np.linalg.norm(p[i] - tr[-1]) >= self.trail_step:
                tr.append(p[i].copy())
                grew = True
        self.frames.append(_Frame(self.t, p, d))
        if len(self.frames) > self.max_frames:
            self.frames = self.frames[::2]
        self._bump("agents")
        if grew:
            self._bump("trails")

    def _apply_accesses(self, accesses: list) -> None:
        if not accesses:
            return
        now = time.monotonic()
        for a in accesses:
            agent = int(a.get("agent", -1))
            self.accesses.append((_num(a.get("t", self.t)), agent, str(a.get("reason", ""))))
            if 0 <= agent < len(self.access_wall):
                self.access_wall[agent] = now
        self._bump("accesses")

    def _apply_landmarks(self, ev: dict) -> None:
        cov = ev.get("landmark_coverage")
        own = ev.get("landmark_owner")
        try:  # the compact snapshot form of the API's event stream (app.wire)
            if cov is None and isinstance(ev.get(COVERAGE_KEY), str):
                cov = decode_coverage(ev[COVERAGE_KEY])
            if own is None and isinstance(ev.get(OWNER_KEY), str):
                own = decode_owner(ev[OWNER_KEY])
        except ValueError:  # not base64 / odd length: ignore this snapshot, keep the last one
            pass
        if cov is None and own is None:
            return
        m_expected = None if self.q is None else len(self.q)
        if own is not None:
            own = np.asarray(own, dtype=np.int16)
            if m_expected is None or len(own) == m_expected:
                self.owner = own
        if cov is not None:
            cov = np.asarray(cov, dtype=np.float32)
            if m_expected is None or len(cov) == m_expected:
                self.coverage = cov
        self._snapshot()
        self._bump("coverage")

    def _snapshot(self) -> None:
        if self.owner is not None:
            snap = ("owner", self.owner.copy())
        elif self.coverage is not None:
            snap = ("coverage", np.round(np.clip(self.coverage, 0, 1) * 255).astype(np.uint8))
        else:
            return
        self.snapshots.append((self.t, *snap))
        if len(self.snapshots) > self.max_snapshots:
            # Keep the first and the latest, thin the middle.
            self.snapshots = self.snapshots[:1] + self.snapshots[1:-1:2] + self.snapshots[-1:]

    def finish(self, status: str, result: dict | None = None) -> None:
        """Mark the plan ended (``succeeded`` / ``failed`` / ``cancelled``) and keep its result."""
        with self.lock:
            self.status = status
            if result is not None:
                self.result = result
                self._apply_result(result)
            self._bump("status")

    def _apply_result(self, result: dict) -> None:
        agents = result.get("agents") or []
        if agents and len(agents) == self.n_agents:
            self.path_length = np.array(
                [_num(a.get("path_length_m"), self.path_length[i]) for i, a in enumerate(agents)]
            )
        if result.get("coverage_fraction") is not None:
            self.coverage_fraction = float(result["coverage_fraction"])
        for key in ("landmark_coverage", "landmark_final_coverage", "final_coverage"):
            cov = result.get(key)
            if isinstance(cov, list) and self.q is not None and len(cov) == len(self.q):
                self.coverage = np.asarray(cov, dtype=np.float32)
                self._snapshot()
                self._bump("coverage")
                break
        part = result.get("partition") or result.get("final_partition")
        if isinstance(part, list) and self.q is not None and len(part) == len(self.q):
            self.owner = np.asarray(part, dtype=np.int16)
            self._snapshot()
            self._bump("coverage")
        self._bump("history")

    def set_missions(self, paths: list, photos=None, waypoints=None) -> None:
        """Final missions in the structure frame: ``paths`` one (K, 3) polyline per UAV,
        ``photos (P, 3)`` photo positions, ``waypoints (W, 3)``."""
        with self.lock:
            self.missions = {
                "paths": [self.local(pth) for pth in paths if len(pth) >= 2],
                "photos": None if photos is None or len(photos) == 0 else self.local(photos),
                "waypoints": None if waypoints is None or len(waypoints) == 0 else self.local(waypoints),
            }
            self._bump("missions")

    # ------------------------------------------------------------------ reading

    @property
    def finished(self) -> bool:
        return self.status in TERMINAL_STATES

    @property
    def t_end(self) -> float:
        with self.lock:
            return self.frames[-1].t if self.frames else self.t

    def access_counts(self) -> np.ndarray:
        """``(N,) int`` cloud accesses per UAV so far."""
        with self.lock:
            counts = np.zeros(self.n_agents, dtype=int)
            for _, agent, _ in self.accesses:
                if 0 <= agent < self.n_agents:
                    counts[agent] += 1
            return counts

    def landmark_colors(self, coverage=None, owner=None) -> np.ndarray | None:
        """``(M, 3) uint8`` colours for the current (or given) coverage/ownership; None when
        the landmark positions are not known yet."""
        with self.lock:
            if self.q is None:
                return None
            owner = self.owner if owner is None and coverage is None else owner
            coverage = self.coverage if coverage is None else coverage
            if owner is not None and len(owner) == len(self.q):
                return owner_colors(owner, self.n_agents)
            if coverage is None or len(coverage) != len(self.q):
                return coverage_colors(np.zeros(len(self.q)))
            return coverage_colors(coverage)

    def frame_at(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """UAV positions and axes at simulated time ``t`` (linear interpolation between the
        recorded frames): ``(N, 3), (N, 3)`` float32, or None before any frame."""
        with self.lock:
            if not self.frames:
                return None
            ts = np.fromiter((f.t for f in self.frames), float, len(self.frames))
            k = int(np.searchsorted(ts, t, side="right"))
            if k <= 0:
                f = self.frames[0]
                return f.p, f.n
            if k >= len(ts):
                f = self.frames[-1]
                return f.p, f.n
            a, b = self.frames[k - 1], self.frames[k]
            w = 0.0 if b.t <= a.t else (t - a.t) / (b.t - a.t)
            n = (1 - w) * a.n + w * b.n
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
            return ((1 - w) * a.p + w * b.p).astype(np.float32), n.astype(np.float32)

    def trails_until(self, t: float) -> list[np.ndarray]:
        """Per UAV ``(K, 3) float32`` polyline of recorded positions up to time ``t``."""
        with self.lock:
            pts = [f.p for f in self.frames if f.t <= t]
            if not pts:
                return [np.zeros((0, 3), np.float32) for _ in range(self.n_agents)]
            arr = np.stack(pts)  # (T, N, 3)
            return [arr[:, i] for i in range(arr.shape[1])]

    def colors_at(self, t: float) -> np.ndarray | None:
        """Landmark colours of the latest snapshot at or before ``t``."""
        with self.lock:
            if self.q is None:
                return None
            snap = None
            for s in self.snapshots:
                if s[0] <= t + 1e-9:
                    snap = s
                else:
                    break
            if snap is None:
                return coverage_colors(np.zeros(len(self.q)))
            if snap[1] == "owner":
                return owner_colors(snap[2], self.n_agents)
            return coverage_colors(snap[2].astype(np.float32) / 255.0)

    def accesses_between(self, t0: float, t1: float) -> list[tuple[float, int, str]]:
        with self.lock:
            return [a for a in self.accesses if t0 < a[0] <= t1]

    def trail_arrays(self) -> list[np.ndarray]:
        with self.lock:
            return [np.asarray(tr, dtype=np.float32).reshape(-1, 3) for tr in self.trails]


def _num(value, default=float("nan")) -> float:
    try:
        return default if value is None else float(value)
    except (TypeError, ValueError):
        return default


def polyline_segments(paths: list[np.ndarray], colors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polylines ``[(K_i, 3)]`` with one colour each ``(len, 3) uint8`` -> line-segment
    arrays ``(S, 2, 3) float32`` and ``(S, 2, 3) uint8`` for one batched draw call."""
    segs, cols = [], []
    for i, path in enumerate(paths):
        path = np.asarray(path, dtype=np.float32).reshape(-1, 3)
        if len(path) < 2:
            continue
        s = np.stack([path[:-1], path[1:]], axis=1)
        segs.append(s)
        cols.append(np.broadcast_to(colors[i % len(colors)], s.shape).astype(np.uint8))
    if not segs:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    return np.concatenate(segs), np.concatenate(cols)
