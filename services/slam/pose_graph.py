"""The SLAM pose graph: key-frame poses (nodes) and relative-pose edges with covariances.

Nodes are map-frame poses (x, y [m], theta [rad]). An edge (i, j, dx, dy, dth) says "node j seen
from node i is at (dx, dy, dth)" (robot frame of i) with std (sigma_xy [m], sigma_theta [rad]);
``kind`` is "seq" (consecutive key frames, the front end's scan matching) or "loop" (a loop
closure). Optimisation: GTSAM (Pose2, BetweenFactorPose2, a prior on node 0, Levenberg-Marquardt)
with graduated non-convexity (GNC, truncated least squares) on the loop edges by default (or a
Cauchy / Huber M-estimator); after it, loop edges the solver weighted out or whose Mahalanobis
error is still beyond the chi^2 gate are dropped as outliers and the graph re-optimised from the
previous estimate, so a false closure cannot fold the map. gtsam is imported lazily (~40 MB).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def gtsam_error() -> str | None:
    """None when gtsam is installed (found, not imported: the import costs ~40 MB), else why not."""
    import importlib.util  # noqa: PLC0415

    if importlib.util.find_spec("gtsam") is None:
        return "gtsam not installed; pip install gtsam (see requirements.txt)"
    return None


@dataclass(frozen=True)
class Edge:
    """A relative-pose constraint between nodes i and j (see the module docstring)."""

    i: int
    j: int
    dx: float
    dy: float
    dth: float
    sigma_xy: float
    sigma_theta: float
    kind: str = "seq"
    cov: tuple | None = None    # full 3x3 covariance (row-major, 9 floats) [m^2, m rad, rad^2]; overrides the sigmas

    def to_list(self) -> list:
        return [self.i, self.j, self.dx, self.dy, self.dth, self.sigma_xy, self.sigma_theta, self.kind,
                None if self.cov is None else list(self.cov)]

    def covariance(self) -> np.ndarray:
        if self.cov is not None:
            return np.asarray(self.cov, np.float64).reshape(3, 3)
        return np.diag([self.sigma_xy ** 2, self.sigma_xy ** 2, self.sigma_theta ** 2])


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def relative_np(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Robot-frame motion from poses a (..., 3) to b (..., 3)."""
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([c * dx + s * dy, -s * dx + c * dy, _wrap(b[..., 2] - a[..., 2])], axis=-1)


class PoseGraph:
    """Nodes (N, 3) and edges; ``optimise`` returns new node poses (the graph keeps its edges)."""

    def __init__(self) -> None:
        self.poses = np.zeros((0, 3))
        self.stamps: list[float] = []
        self.edges: list[Edge] = []
        self.rejected_loops = 0      # loop edges dropped as outliers by optimise()

    def __len__(self) -> int:
        return len(self.poses)

    def add_node(self, pose, stamp: float) -> int:
        self.poses = np.vstack([self.poses, np.asarray(pose, np.float64).reshape(1, 3)])
        self.stamps.append(float(stamp))
        return len(self.poses) - 1

    def add_edge(self, edge: Edge) -> None:
        if not (0 <= edge.i < len(self) and 0 <= edge.j < len(self)) or edge.i == edge.j:
            raise ValueError(f"edge {edge.i}->{edge.j}: nodes must exist and differ ({len(self)} nodes)")
        if not (edge.sigma_xy > 0 and edge.sigma_theta > 0):
            raise ValueError(f"edge {edge.i}->{edge.j}: sigmas must be > 0")
        self.edges.append(edge)

    @property
    def loop_edges(self) -> list[Edge]:
        return [e for e in self.edges if e.kind == "loop"]

    def edge_errors(self, poses: np.ndarray, edges: list[Edge] | None = None) -> np.ndarray:
        """Mahalanobis error (chi^2, 3 dof) of each edge at ``poses``."""
        edges = self.edges if edges is None else edges
        if not edges:
            return np.zeros(0)
        ij = np.array([(e.i, e.j) for e in edges])
        meas = np.array([(e.dx, e.dy, e.dth) for e in edges])
        info = np.linalg.inv(np.array([e.covariance() for e in edges]))
        d = relative_np(poses[ij[:, 0]], poses[ij[:, 1]]) - meas
        d[:, 2] = _wrap(d[:, 2])
        return np.einsum("ni,nij,nj->n", d, info, d)

    def optimise(self, robust_kernel: str = "gnc", chi2_gate: float = 16.3, iterations: int = 50,
                 initial: np.ndarray | None = None) -> np.ndarray:
        """Optimised poses (N, 3); node 0 fixed. Loop edges the solver finds to be outliers
        (GNC weight < 0.5, or a chi^2 still beyond ``chi2_gate`` after the solve) are dropped
        (counted in ``rejected_loops``) and the graph solved again without them."""
        x0 = self.poses if initial is None else initial
        if len(self) < 2 or not self.edges:
            return x0.copy()
        out, weights = self._solve(x0, robust_kernel, iterations, chi2_gate)
        loops = [k for k, e in enumerate(self.edges) if e.kind == "loop"]
        if loops:
            err = self.edge_errors(out, [self.edges[k] for k in loops])
            bad = {k for k, v in zip(loops, err) if v > chi2_gate}
            if weights is not None:
                bad |= {k for k in loops if weights[k] < 0.5}
            if bad:
                self.edges = [e for k, e in enumerate(self.edges) if k not in bad]
                self.rejected_loops += len(bad)
                out, _ = self._solve(x0, "none" if robust_kernel == "gnc" else robust_kernel, iterations, chi2_gate)
        return out

    def _solve(self, x0: np.ndarray, robust_kernel: str, iterations: int, chi2_gate: float):
        """(poses, GNC weights per edge or None). ``gnc``: graduated non-convexity with a truncated
        quadratic (GTSAM GncLMOptimizer; the prior and sequential edges are known inliers, so loop
        closures far off the initial estimate are still found when true and ignored when false);
        ``cauchy`` / ``huber``: M-estimators on loop edges; ``none``: plain least squares."""
        import gtsam  # noqa: PLC0415 - lazy

        g = gtsam.NonlinearFactorGraph()
        g.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(*x0[0]), gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-4, 1e-4, 1e-5]))))
        for e in self.edges:
            noise = gtsam.noiseModel.Gaussian.Covariance(e.covariance()) if e.cov is not None else \
                gtsam.noiseModel.Diagonal.Sigmas(np.array([e.sigma_xy, e.sigma_xy, e.sigma_theta]))
            if e.kind == "loop" and robust_kernel in ("cauchy", "huber"):
                est = gtsam.noiseModel.mEstimator.Cauchy.Create(1.0) if robust_kernel == "cauchy" \
                    else gtsam.noiseModel.mEstimator.Huber.Create(1.345)
                noise = gtsam.noiseModel.Robust.Create(est, noise)
            g.add(gtsam.BetweenFactorPose2(e.i, e.j, gtsam.Pose2(e.dx, e.dy, e.dth), noise))
        values = gtsam.Values()
        for k, p in enumerate(x0):
            values.insert(k, gtsam.Pose2(*p))
        weights = None
        loops = [k for k, e in enumerate(self.edges) if e.kind == "loop"]
        if robust_kernel == "gnc" and loops:
            lm = gtsam.LevenbergMarquardtParams()
            lm.setMaxIterations(iterations)
            params = gtsam.GncLMParams(lm)
            params.setLossType(gtsam.GncLossType.TLS)
            params.setKnownInliers([0] + [k + 1 for k, e in enumerate(self.edges) if e.kind != "loop"])
            opt = gtsam.GncLMOptimizer(g, values, params)
            opt.setInlierCostThresholds(0.5 * chi2_gate)     # factor error = chi^2 / 2
            res = opt.optimize()
            w = np.asarray(opt.getWeights(), np.float64)
            weights = w[1:]                                  # per edge (factor 0 is the prior)
        else:
            params = gtsam.LevenbergMarquardtParams()
            params.setMaxIterations(iterations)
            res = gtsam.LevenbergMarquardtOptimizer(g, values, params).optimize()
        out = np.empty_like(x0)
        for k in range(len(x0)):
            p = res.atPose2(k)
            out[k] = (p.x(), p.y(), p.theta())
        return out, weights

    # --- persistence -----------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"poses": np.ascontiguousarray(self.poses, np.float64).tobytes(), "n": len(self),
                "stamps": list(self.stamps), "edges": [e.to_list() for e in self.edges],
                "rejected_loops": self.rejected_loops}

    @classmethod
    def from_dict(cls, d: dict) -> "PoseGraph":
        g = cls()
        n = int(d["n"])
        g.poses = np.frombuffer(d["poses"], np.float64).reshape(n, 3).copy()
        g.stamps = [float(s) for s in d["stamps"]]
        g.edges = [Edge(int(e[0]), int(e[1]), float(e[2]), float(e[3]), float(e[4]), float(e[5]), float(e[6]),
                        str(e[7]), None if len(e) < 9 or e[8] is None else tuple(float(v) for v in e[8]))
                   for e in d["edges"]]
        g.rejected_loops = int(d.get("rejected_loops", 0))
        if len(g.stamps) != n:
            raise ValueError(f"pose graph: {n} poses but {len(g.stamps)} stamps")
        return g


def chain_variance(edges: list[Edge], i: int, j: int, length_m: float) -> tuple[float, float]:
    """Approximate (translation [m^2], rotation [rad^2]) variance of node j relative to node i
    accumulated along the sequential edges between them (rotation errors lever over length_m)."""
    vxy = vth = 0.0
    lo, hi = min(i, j), max(i, j)
    for e in edges:
        if e.kind == "seq" and lo <= e.i < hi:
            c = e.covariance()
            vxy += 0.5 * (c[0, 0] + c[1, 1])
            vth += c[2, 2]
    return vxy + length_m ** 2 * vth / 3.0, vth


def path_lengths(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length [m] at each node."""
    if len(poses) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))
