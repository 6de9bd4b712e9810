"""A Gaussian-mixture pose prior (SMPLify's), trained on retargeted motion capture.

The pose vector is the fitting skeleton's local joint rotations without the global orientation,
``pose[:, 1:].reshape(-1, 3 (J - 1))`` (rotation vectors, radians). The energy of a pose is SMPLify's
"closest component" approximation of the mixture's negative log-likelihood:

    E(x) = min_k [ 0.5 (x - mu_k)^T P_k (x - mu_k) - log w_k + 0.5 log det(Sigma_k) ] - c

with P_k = Sigma_k^-1 and c the minimum of the constant part, so a pose at the best component's mean has
energy 0. Training (:func:`fit_gmm`) is plain EM with k-means++ initialisation and a ridge on the
covariances; :func:`train_pose_prior` reads the split's train clips only.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from monocap.errors import FormatError
from monocap.mocap.split import DATA_DIR

PRIOR_DIR = DATA_DIR / "priors"


@dataclass(frozen=True)
class GMMPrior:
    """weights (K,), means (K, D), precisions (K, D, D), log_normalizers (K,) = -log w + 0.5 log det Sigma."""

    weights: np.ndarray
    means: np.ndarray
    precisions: np.ndarray
    log_normalizers: np.ndarray
    joint_names: tuple[str, ...]
    source: str

    @property
    def dim(self) -> int:
        return self.means.shape[1]

    def save(self, path: Path) -> Path:
        np.savez(
            path,
            weights=self.weights,
            means=self.means,
            precisions=self.precisions,
            log_normalizers=self.log_normalizers,
            joint_names=np.array(self.joint_names),
            source=np.array(self.source),
        )
        return path

    @classmethod
    def load(cls, path: Path) -> "GMMPrior":
        try:
            with np.load(path) as d:
                return cls(
                    d["weights"], d["means"], d["precisions"], d["log_normalizers"],
                    tuple(str(n) for n in d["joint_names"]), str(d["source"]),
                )  # fmt: skip
        except (OSError, KeyError, ValueError) as err:
            raise FormatError(f"{path}: not a monocap GMM prior: {err}") from err

    def energy(self, pose_body: torch.Tensor) -> torch.Tensor:
        """(..., D) body pose vectors -> (...) energies (closest-component negative log-likelihood)."""
        dtype = pose_body.dtype
        means = torch.as_tensor(self.means, dtype=dtype)
        prec = torch.as_tensor(self.precisions, dtype=dtype)
        lognorm = torch.as_tensor(self.log_normalizers - self.log_normalizers.min(), dtype=dtype)
        d = pose_body[..., None, :] - means  # (..., K, D)
        maha = torch.einsum("...ki,kij,...kj->...k", d, prec, d)
        return (0.5 * maha + lognorm).min(dim=-1).values


def _kmeans_pp(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    centres = [x[rng.integers(len(x))]]
    for _ in range(1, k):
        d2 = np.min([((x - c) ** 2).sum(1) for c in centres], axis=0)
        centres.append(x[rng.choice(len(x), p=d2 / d2.sum())])
    return np.array(centres)


def fit_gmm(x: np.ndarray, k: int = 8, iterations: int = 100, ridge: float = 1e-3, seed: int = 0):
    """EM for a full-covariance Gaussian mixture. x: (N, D). Returns (weights, means, covariances)."""
    rng = np.random.default_rng(seed)
    n, dim = x.shape
    means = _kmeans_pp(x, k, rng)
    cov = np.tile(np.cov(x.T) + ridge * np.eye(dim), (k, 1, 1))
    weights = np.full(k, 1.0 / k)
    previous = -np.inf
    for _ in range(iterations):
        log_p = np.empty((n, k))
        for j in range(k):
            _, logdet = np.linalg.slogdet(cov[j])
            d = x - means[j]
            sol = np.linalg.solve(cov[j], d.T).T
            log_p[:, j] = np.log(weights[j]) - 0.5 * (logdet + (d * sol).sum(1) + dim * np.log(2 * np.pi))
        top = log_p.max(1, keepdims=True)
        log_like = top[:, 0] + np.log(np.exp(log_p - top).sum(1))
        resp = np.exp(log_p - log_like[:, None])
        nk = resp.sum(0) + 1e-9
        weights = nk / n
        means = (resp.T @ x) / nk[:, None]
        for j in range(k):
            d = x - means[j]
            cov[j] = (resp[:, j, None] * d).T @ d / nk[j] + ridge * np.eye(dim)
        total = log_like.mean()
        if total - previous < 1e-6:
            break
        previous = total
    return weights, means, cov


def train_pose_prior(k: int = 8, seed: int = 0, stride: int = 1):
    """Retarget the split's *train* clips to Anny and fit the mixture. Returns a :class:`GMMPrior`."""
    from monocap.body import load_body_model
    from monocap.mocap.bvh import read_bvh
    from monocap.mocap.retarget import retarget_bvh
    from monocap.mocap.split import load_split

    body = load_body_model("anny")
    split = load_split()
    poses = []
    for path in split.paths("train"):
        motion = retarget_bvh(read_bvh(path), body, np.full(body.shape_dim, 0.5), fps=30.0, name=path.stem)
        poses.append(motion.pose[::stride, 1:].reshape(len(motion.pose[::stride]), -1))
    x = np.concatenate(poses)
    weights, means, cov = fit_gmm(x, k=k, seed=seed)
    precisions = np.linalg.inv(cov)
    log_norm = -np.log(weights) + 0.5 * np.linalg.slogdet(cov)[1]
    return GMMPrior(
        weights, means, precisions, log_norm, tuple(body.joint_names[1:]), "train: " + ", ".join(split.train)
    ), len(x)


def default_prior_path(body_model: str = "anny") -> Path:
    return PRIOR_DIR / f"{body_model}_gmm8.npz"
