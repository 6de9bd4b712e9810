"""A Gaussian-mixture pose prior (SMPLify's), trained on retargeted motion capture.

The pose vector is the fitting skeleton's local joint rotations without the global orientation,
``pose[:, 1:].reshape(-1, 3 (J - 1))`` (rotation vectors, radians). The energy of a pose is SMPLify's
"closest component" approximation of the mixture's negative log-likelihood:

    E(x) = min_k [ 0.5 (x - mu_k)^T P_k (x - mu_k) - log w_k + 0.5 log det(Sigma_k) ] - c

with P_k = Sigma_k^-1 and c the minimum of the constant part, so a pose at the best component's mean has
energy 0. Training (:func:`fit_gmm`) is plain EM with k-means++ initialisation and a ridge on the
covariances; :func:`train_pose_prior` reads the split's train clips only, adds their mirror images, and picks
the ridge by leaving one CMU subject's training clips out at a time
(:func:`choose_ridge`): with a few thousand poses in 63
dimensions, a small ridge makes a prior that knows only its training clips (every unseen pose, the rest pose
included, costs hundreds).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from monocap.errors import FormatError, MissingDataError
from monocap.layout import flip_indices
from monocap.mocap.split import TRAIN_DIRS, clip_name
from monocap.paths import packaged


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

    @classmethod
    def from_mixture(
        cls, weights: np.ndarray, means: np.ndarray, cov: np.ndarray, joint_names: tuple[str, ...], source: str
    ) -> "GMMPrior":
        """A prior from a mixture's weights (K,), means (K, D) and covariances (K, D, D)."""
        log_norm = -np.log(weights) + 0.5 * np.linalg.slogdet(cov)[1]
        return cls(weights, means, np.linalg.inv(cov), log_norm, tuple(joint_names), source)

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


def _component_log_densities(x: np.ndarray, weights: np.ndarray, means: np.ndarray, cov: np.ndarray):
    """(N, D) points -> (N, K) log(w_k N(x | mu_k, Sigma_k)) and (N,) the mixture's log density."""
    log_p = np.empty((len(x), len(weights)))
    for j in range(len(weights)):
        _, logdet = np.linalg.slogdet(cov[j])
        d = x - means[j]
        maha = (d * np.linalg.solve(cov[j], d.T).T).sum(1)
        log_p[:, j] = np.log(weights[j]) - 0.5 * (logdet + maha + x.shape[1] * np.log(2 * np.pi))
    top = log_p.max(1, keepdims=True)
    return log_p, top[:, 0] + np.log(np.exp(log_p - top).sum(1))


def fit_gmm(x: np.ndarray, k: int = 8, iterations: int = 100, ridge: float = 1e-3, seed: int = 0):
    """EM for a full-covariance Gaussian mixture. x: (N, D). Returns (weights, means, covariances)."""
    rng = np.random.default_rng(seed)
    n, dim = x.shape
    means = _kmeans_pp(x, k, rng)
    cov = np.tile(np.cov(x.T) + ridge * np.eye(dim), (k, 1, 1))
    weights = np.full(k, 1.0 / k)
    previous = -np.inf
    for _ in range(iterations):
        log_p, log_like = _component_log_densities(x, weights, means, cov)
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


def mirror_body_pose(pose_body: np.ndarray, joint_names: tuple[str, ...]) -> np.ndarray:
    """(..., J, 3) local joint rotations (rotation vectors) of the joints ``joint_names`` -> the left-right
    mirror image of the pose: left and right joints swap, and the rotations about the body's up (y) and
    forward (z) axes change sign (the skeleton's rest frames are mirror-symmetric)."""
    return pose_body[..., list(flip_indices(joint_names)), :] * np.array([1.0, -1.0, -1.0])


def log_likelihood(x: np.ndarray, weights: np.ndarray, means: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """(N, D) points -> (N,) log densities under the full mixture."""
    return _component_log_densities(x, weights, means, cov)[1]


#: Candidate covariance ridges (radians^2) for the leave-one-clip-out choice.
RIDGES = (1e-3, 3e-3, 1e-2, 3e-2, 1e-1)


def choose_ridge(
    clips: list[np.ndarray], k: int, seed: int = 0, ridges=RIDGES, groups: list | None = None
) -> tuple[float, dict]:
    """The covariance ridge with the best held-out likelihood, leaving out each group of training clips in turn
    (default: each clip; train clips only, the score clips never enter). clips: a list of (N_i, D) pose arrays;
    groups: a label per clip (the CMU subject, say: clips of one subject are held out together). Returns the
    ridge and {ridge: mean held-out log-likelihood per pose, over the groups}."""
    labels = list(range(len(clips))) if groups is None else list(groups)
    folds = sorted(set(labels), key=str)
    if len(folds) < 2:
        raise ValueError("choosing the ridge by leaving clips out needs at least two groups of training clips")
    scores = {}
    for ridge in ridges:
        held = []
        for fold in folds:
            rest = np.concatenate([c for c, g in zip(clips, labels, strict=True) if g != fold])
            out = np.concatenate([c for c, g in zip(clips, labels, strict=True) if g == fold])
            weights, means, cov = fit_gmm(rest, k=k, ridge=ridge, seed=seed)
            held.append(log_likelihood(out, weights, means, cov).mean())
        scores[ridge] = float(np.mean(held))
    return max(scores, key=scores.get), scores


def train_pose_prior(
    k: int = 8, seed: int = 0, stride: int = 1, ridge: float | None = None, clips_dirs: tuple[Path, ...] = TRAIN_DIRS
):
    """Retarget the split's *train* clips (found in ``clips_dirs``, development data) to Anny, add each
    pose's mirror image, and fit the mixture, with the covariance ridge chosen by :func:`choose_ridge` (one CMU
    subject's clips held out at a time) unless given. Returns a :class:`GMMPrior`, the number of poses and the
    held-out scores per ridge ({} when the ridge was given)."""
    from monocap.body import load_body_model
    from monocap.mocap.bvh import read_bvh
    from monocap.mocap.retarget import retarget_bvh
    from monocap.mocap.split import cmu_trial, load_split

    split = load_split()
    paths = split.train_paths(clips_dirs)  # before the body model: a missing clip fails at once
    body = load_body_model("anny")
    names = tuple(body.joint_names[1:])
    clips, subjects = [], []
    for path in paths:
        motion = retarget_bvh(read_bvh(path), body, np.full(body.shape_dim, 0.5), fps=30.0, name=clip_name(path))
        pose = motion.pose[::stride, 1:]
        clips.append(np.concatenate([pose, mirror_body_pose(pose, names)]).reshape(2 * len(pose), -1))
        trial = cmu_trial(clip_name(path))
        subjects.append(trial[0] if isinstance(trial, tuple) else trial)
    scores = {}
    if ridge is None:
        ridge, scores = choose_ridge(clips, k, seed, groups=subjects)
    x = np.concatenate(clips)
    weights, means, cov = fit_gmm(x, k=k, seed=seed, ridge=ridge)
    source = (f"train: {len(split.train)} clips of the split ({len(set(subjects))} CMU subjects) and their "
              f"mirror images; ridge {ridge:g}")  # fmt: skip
    return GMMPrior.from_mixture(weights, means, cov, names, source), len(x), scores


def default_prior_path(body_model: str = "anny") -> Path:
    """The trained prior shipped for ``body_model`` (``monocap/data/priors/NAME_gmm8.npz``). Raises
    :class:`MissingDataError` when none is shipped for it (SMPL and SMPL-X take SMPLify's own file)."""
    try:
        return packaged("priors", f"{body_model}_gmm8.npz")
    except MissingDataError as err:
        raise MissingDataError(
            f"no pose prior shipped for body model {body_model}: pass --prior with SMPLify's gmm_08.pkl "
            "(or a monocap .npz prior)"
        ) from err


def load_smplify_gmm(path: Path, joint_names: tuple[str, ...]) -> GMMPrior:
    """SMPLify's own mixture file (``gmm_08.pkl``: a pickled dict of ``means`` (K, D), ``covars`` (K, D, D)
    and ``weights`` (K,), trained on CMU poses of SMPL's 23 body joints) as a :class:`GMMPrior` over the
    fitting joints ``joint_names`` (root first). D must be at least 3 (J - 1): a file for more joints (SMPL's
    23 for SMPL-X's 21 body joints, the same first 21) is marginalized onto the first 3 (J - 1) dimensions,
    which for a Gaussian is dropping the other rows and columns."""
    import pickle

    try:
        with open(path, "rb") as f:
            data = pickle.load(f, encoding="latin1")
        means, covars, weights = (np.asarray(data[k], dtype=np.float64) for k in ("means", "covars", "weights"))
    except (OSError, pickle.UnpicklingError, EOFError, KeyError, TypeError, ValueError) as err:
        raise FormatError(f"{path}: not SMPLify's mixture file (a dict of means, covars, weights): {err}") from err
    d = 3 * (len(joint_names) - 1)
    k = len(weights)
    if means.ndim != 2 or means.shape[0] != k or covars.shape != (k, means.shape[1], means.shape[1]):
        raise FormatError(f"{path}: means {means.shape}, covars {covars.shape}, weights {weights.shape} disagree")
    if means.shape[1] < d:
        raise FormatError(f"{path}: a mixture over {means.shape[1]} dimensions; the body model needs {d}")
    try:
        prior = GMMPrior.from_mixture(
            weights, means[:, :d], covars[:, :d, :d], joint_names[1:], f"SMPLify's mixture {path.name}"
        )
    except np.linalg.LinAlgError as err:
        raise FormatError(f"{path}: a covariance is singular: {err}") from err
    if not (np.isfinite(prior.precisions).all() and (weights > 0).all()):
        raise FormatError(f"{path}: non-finite precisions or non-positive weights")
    return prior


def load_prior(model, path: Path | None = None) -> GMMPrior:
    """The pose prior for body model ``model``: ``path`` if given (a monocap ``.npz`` or SMPLify's ``.pkl``),
    else the trained prior shipped for it (Anny's). Raises :class:`FormatError` when there is none or its
    dimensions do not fit the model."""
    path = default_prior_path(model.name) if path is None else Path(path)
    prior = load_smplify_gmm(path, model.joint_names) if path.suffix == ".pkl" else GMMPrior.load(path)
    if prior.dim != 3 * (model.num_joints - 1):
        raise FormatError(
            f"{path}: a prior over {prior.dim} dimensions; body model {model.name} has {model.num_joints - 1} "
            f"body joints ({3 * (model.num_joints - 1)} dimensions)"
        )
    return prior
