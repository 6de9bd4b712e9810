"""The run as a library call: what ``monocap run`` and ``monocap demo`` compose, for Python users and for the
commands that wrap it (batch, refine, reconstruct), stage by stage.

``run_video(video, out, RunConfig(...))`` decodes the video's frame selection, detects (MediaPipe), fits and
writes every output into ``out`` (the records ``video``, ``detections``, ``motion``, ``camera``, then
``motion.bvh``, ``motion.glb``, ``overlay.mp4``, ``trajectory.png``, ``report.html`` and, with a ground-truth
sequence, ``metrics.json``; last ``timings.json``, what each stage cost), and returns what each stage wrote
and how long it took. A missing detector, video, body model or prior fails before any work is done, and
before anything is written.
"""

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from monocap.errors import MonocapError

#: The exports `monocap run --skip` can leave out.
OUTPUTS = ("overlay", "trajectory", "bvh", "glb", "report")
#: `monocap run --camera`: decide, or force a still or a moving camera.
CAMERAS = ("auto", "static", "moving")


@dataclass(frozen=True)
class BodyChoice:
    """Which body model to fit, and its pose prior.

    name: ``anny`` (embedded, with its trained prior), ``smpl`` or ``smplx`` (the user's files).
    model_path: SMPL or SMPL-X model file or folder (required for smpl, smplx).
    prior: pose prior file: SMPLify's ``gmm_08.pkl`` (required for smpl, smplx) or a monocap ``.npz``.
    """

    name: str = "anny"
    model_path: Path | None = None
    prior: Path | None = None

    def load(self):
        """(body model, pose prior); raises the loaders' typed errors for missing files."""
        from monocap.body import load_body_model
        from monocap.priors.gmm import load_prior

        model = load_body_model(self.name, self.model_path)
        return model, load_prior(model, self.prior)


@dataclass(frozen=True)
class FitOptions:
    """How the fit stage runs.

    per_frame: the per-frame baseline (no temporal terms, no warm start).
    intrinsics: FX FY CX CY in pixels; else ``fov``, a horizontal field of view in degrees; else monocap's
    default focal length (:func:`monocap.fit.pipeline.intrinsics_for`).
    save_vertices: also store the mesh (``vertices_cam``, ``faces``) in the motion record.
    motion_prior: the temporal fit uses the learned motion prior (:mod:`monocap.priors.motion`) where one is
    shipped for the body model (Anny's), the clip resampled to its 30 frames/s inside the energy when its rate
    differs (10-240 frames/s); False: the ablation without it.
    """

    per_frame: bool = False
    intrinsics: tuple[float, float, float, float] | None = None
    fov: float | None = None
    save_vertices: bool = False
    motion_prior: bool = True


@dataclass(frozen=True)
class RunConfig:
    """Options of :func:`run_video` (the flags of ``monocap run``).

    fit: how the fit runs; body: which body model and prior.
    fps: image folders' frame rate (default 30); for a video file a target rate (sets the stride).
    overlay: draw the fitted ``mesh`` or ``skeleton`` in ``overlay.mp4``; draw_keypoints: the detections too.
    skip: exports not to write (a subset of :data:`OUTPUTS`).
    gt: a synthetic sequence folder to score the motion against (``metrics.json``, and in the report).
    camera: ``auto`` checks whether the camera stands still (:mod:`monocap.camera.motion`), records the decision
    (``camera_check.json``, the report), and tracks a camera that moves (:mod:`monocap.camera.track`,
    ``camera_track.json``) so that the fit is in one world frame with it; ``static`` skips the check and fits
    a still camera, ``moving`` skips it and tracks. A camera that cannot be tracked (too little background)
    is fitted as still, with a warning in the notes, the report and ``camera_track.json``.
    refine: :class:`monocap.refine.run.RefineOptions` to refine the fit by the video's pixels (002) after the
    exports (``monocap run --refine``): the folder then holds what ``monocap refine`` writes; a moving camera
    raises :class:`monocap.refine.optimize.RefineError` once the run's own outputs are written.
    reconstruct: :class:`monocap.online.run.ReconstructOptions` to reconstruct scene and avatar online (001)
    after the exports (``monocap run --reconstruct``) into ``OUT/reconstruct``; a still camera raises
    :class:`monocap.online.system.ReconstructError` once the run's own outputs are written.
    person: whom to fit: ``main`` (the main subject, :mod:`monocap.detect.subject`), a track id, or ``all``
    (every person, each in ``people/ID/``, all in the main subject's world; the top-level motion is the main
    subject's, the overlay, GLB and report show everyone).
    """

    fit: FitOptions = field(default_factory=FitOptions)
    body: BodyChoice = field(default_factory=BodyChoice)
    fps: float | None = None
    overlay: str = "mesh"
    draw_keypoints: bool = True
    skip: frozenset[str] = frozenset()
    gt: Path | None = None
    camera: str = "auto"
    refine: object | None = None
    reconstruct: object | None = None
    person: str = "main"

    def __post_init__(self) -> None:
        if self.person not in ("main", "all") and not str(self.person).isdigit():
            raise MonocapError(f"person must be main, all or a track id (a number), got {self.person!r}")
        unknown = set(self.skip) - set(OUTPUTS)
        if unknown:
            raise MonocapError(f"unknown outputs to skip: {sorted(unknown)}; choose from {', '.join(OUTPUTS)}")
        if self.overlay not in ("mesh", "skeleton"):
            raise MonocapError(f"overlay must be 'mesh' or 'skeleton', got {self.overlay!r}")
        if self.camera not in CAMERAS:
            raise MonocapError(f"camera must be one of {', '.join(CAMERAS)}, got {self.camera!r}")


@dataclass(frozen=True)
class StageResult:
    """What one stage wrote (its main file) and how long it took (seconds); reused: done by an earlier run
    (``resume``) and taken as it was (``seconds`` is that run's)."""

    path: Path
    seconds: float
    reused: bool = False


@dataclass(frozen=True)
class RunResult:
    """stages: {stage: :class:`StageResult`} in the order they ran (``detect``, ``camera``, ``fit``, then the
    exports); notes: lines for the user: the camera check's decision (and a warning when the camera moves),
    exports left out for a reason other than ``skip``; load_seconds: loading the body model, its priors and
    the video's header before the first stage."""

    stages: dict[str, StageResult]
    notes: tuple[str, ...] = ()
    load_seconds: float = 0.0


def process_age() -> float | None:
    """Seconds since this process started (Linux: ``/proc/self/stat``, 10 ms steps), or None where unknown:
    what a run spends starting up (the interpreter, imports, arguments) before :func:`run_video` is called."""
    import os

    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        started = int(fields[19]) / os.sysconf("SC_CLK_TCK")  # starttime: clock ticks after boot
        return max(0.0, time.clock_gettime(time.CLOCK_BOOTTIME) - started)
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def write_timings(out: Path, result: RunResult, frames: int, start_up: float | None, total: float) -> Path:
    """``timings.json``: what the run cost: ``start_up_s`` (process start to the run, null where unknown),
    ``load_s``, ``stages_s`` (each stage, in order), ``reused`` (the stages a resumed run took as done, their
    seconds those of the run that did them), ``total_s`` (the run, from the call), ``frames`` and
    ``frames_per_s`` (frames over ``total_s``). `monocap bench run` reads it."""
    record = {
        "start_up_s": None if start_up is None else round(start_up, 3),
        "load_s": round(result.load_seconds, 3),
        "stages_s": {name: round(r.seconds, 3) for name, r in result.stages.items()},
        "reused": [name for name, r in result.stages.items() if r.reused],
        "total_s": round(total, 3),
        "frames": frames,
        "frames_per_s": round(frames / total, 2) if total > 0 else None,
    }
    path = out / "timings.json"
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path


def fit_detections_with(detections, options: FitOptions, model, prior, track=None, ground=None):
    """The fit stage: (Motion, Camera) of ``detections`` with ``options``' intrinsics and mode, in the world of
    a moving camera's ``track`` (:class:`monocap.camera.track.CameraTrack`) when one is given. ``ground``: a still
    camera's known floor ``(normal (3,), offset)`` in its frame (:func:`fit_people_with`'s), which this person's
    planted feet are held on (``monocap.fit.pipeline.fit_detections``; ignored with ``track``)."""
    from monocap.fit.pipeline import fit_detections, intrinsics_for
    from monocap.fit.temporal import FitConfig

    K = intrinsics_for(detections.image_size, options.fov, options.intrinsics)
    config = FitConfig(temporal=not options.per_frame)
    motion_prior = shipped_motion_prior(model) if options.motion_prior and not options.per_frame else None
    return fit_detections(detections, K, model, prior, config, options.save_vertices, track, motion_prior, ground)


def fit_people_with(tracks, main_id: int, main_fit, options: FitOptions, model, prior, track=None, floor=True):
    """Every person of ``tracks`` in one world (``monocap run --person all``). ``main_fit``: (Motion, Camera) of
    person ``main_id`` (the fit stage's). Returns (the main subject's Motion and Camera in that world, {id:
    (Detections, Motion)} of everyone fitted, in track order, and notes for the user: the floor found, and
    warnings for people who could not be fitted).

    A still camera: everyone stands on one floor. The others are fitted alone first, as the main subject was;
    the floor is then found from all of them (:func:`monocap.fit.pipeline.shared_ground`: its direction from
    everyone's foot contacts, its height the mean of everyone's), and everyone, the main subject too, is fitted
    again with their planted feet held on it; the world's floor is last set at the height their feet then give
    (its direction kept). Two fits per person. A moving camera: each person is fitted once in the tracked
    world, which they share; so is a clip too short for a floor. ``floor`` False (an ablation): everyone fitted
    alone, re-expressed in the main subject's world."""
    import numpy as np

    from monocap.fit.pipeline import camera_on_ground, reexpress_motion, shared_ground

    main_motion, main_camera = main_fit
    notes: list[str] = []
    alone: dict[int, tuple] = {}  # id -> (detections, motion, camera)
    for pid in tracks.track_ids.tolist():
        if pid == main_id:
            alone[pid] = (tracks.person(pid), main_motion, main_camera)
            continue
        person = tracks.person(pid)
        try:
            alone[pid] = (person, *fit_detections_with(person, options, model, prior, track))
        except MonocapError as err:
            notes.append(f"warning: person {pid} could not be fitted: {err}")
    still = floor and track is None and main_camera.static and not options.per_frame and len(alone) > 1
    if still:
        try:
            ground = shared_ground([m for _, m, _ in alone.values()])
        except ValueError as err:  # too few contacts (a clip of a frame or two): the main subject's ground
            notes.append(f"warning: no floor shared by everyone ({err}): the main subject's")
            still = False
    if not still:
        people = {
            pid: (d, m if pid == main_id else reexpress_motion(m, c, main_camera)) for pid, (d, m, c) in alone.items()
        }
        return main_motion, main_camera, people, notes
    held = {}
    for pid, (person, motion, fitted_camera) in alone.items():
        try:  # again, their planted feet held on the floor
            held[pid] = (person, *fit_detections_with(person, options, model, prior, None, ground))
        except MonocapError as err:
            notes.append(f"warning: person {pid} could not be fitted on the shared floor ({err}): fitted alone")
            held[pid] = (person, motion, fitted_camera)
    # the world's floor where the feet now stand
    ground = shared_ground([m for _, m, _ in held.values()], normal=ground[0])
    camera = camera_on_ground(main_camera, held[main_id][1], ground)
    down = float(np.degrees(np.arcsin(np.clip(-ground[0][2], -1.0, 1.0))))  # the optical axis below the floor's level
    notes.append(
        f"floor: one for all {len(held)} people, fitted to their feet; the camera {ground[1]:.2f} m above it, "
        f"looking {abs(down):.0f} degrees {'down' if down >= 0 else 'up'}"
    )
    people = {pid: (d, reexpress_motion(m, c, camera)) for pid, (d, m, c) in held.items()}
    return people[main_id][1], camera, people, notes


def shipped_motion_prior(model):
    """The motion prior shipped for ``model`` (Anny's), or None for a body model without one (SMPL, SMPL-X:
    another skeleton)."""
    from monocap.errors import MissingDataError
    from monocap.priors.motion import load_motion_prior

    try:
        return load_motion_prior(body_model=model.name)
    except MissingDataError:
        return None


def track_camera_with(video, detections, options: FitOptions):
    """The camera-tracking stage: :func:`monocap.camera.track.track_camera` from ``options``' intrinsics, the
    focal length refined unless the user gave it (``intrinsics`` or ``fov``)."""
    from monocap.camera.track import track_camera
    from monocap.fit.pipeline import intrinsics_for

    K = intrinsics_for(detections.image_size, options.fov, options.intrinsics)
    given = options.intrinsics is not None or options.fov is not None
    return track_camera(video, detections, K, refine_focal=not given)


def write_camera(camera, video, out: Path) -> Path:
    """``camera.npz/.json`` and ``camera_tum.txt`` (TUM format, the video's timestamps) into ``out``."""
    from monocap.export.tum import write_tum

    path = camera.save(out / "camera")
    write_tum(camera, video.timestamps, out / "camera_tum.txt")
    return path


def track_video(video: Path, out: Path, options: FitOptions | None = None, detections: Path | None = None, fps=None):
    """``monocap track-camera``: the camera-tracking stage alone. Detects the person (to mask them out) unless
    ``detections`` (a saved Detections record of the same frames) is given, tracks the camera and writes
    ``camera.npz/.json`` and ``camera_tum.txt`` (world = the first frame's camera, translations in the
    tracker's unit: no person fit fixes the metric scale here) and ``camera_track.json``. Returns the
    :class:`monocap.camera.track.CameraTrack`."""
    from monocap.types import Camera, Detections
    from monocap.video import open_video

    options = options or FitOptions()
    v = open_video(video, fps=fps)
    if detections is not None:
        det = Detections.load(detections)
        if det.num_frames != v.num_frames:
            raise MonocapError(f"{detections}: {det.num_frames} frames, the video's selection {v.num_frames}")
    else:
        from monocap.detect.people import detect_subject, require_detector

        require_detector()
        tracks, det = detect_subject(v)
        tracks.save(out / "tracks")
        det.save(out / "detections")
        if len(tracks.track_ids) > 1 and tracks.labels is not None:
            det = dataclasses.replace(det, masks=tracks.everyone_masks())  # every person masked out
    track = track_camera_with(v, det, options)
    v.save(out / "video")
    write_track_record(out / "camera_track.json", track)
    write_camera(Camera(track.K, track.rotation, track.translation, v.image_size, False), v, out)
    return track


def write_track_record(path: Path, track, camera=None) -> Path:
    """``camera_track.json``: the tracking's figures (``CameraTrack.as_dict``) and their unit; with the fit's
    ``camera`` (the tracked path in metres, scaled from the person) also the path's length and extent."""
    import numpy as np

    record = {**track.as_dict(), "unit": "tracker (median depth of the first keyframe's points = 1)"}
    if camera is not None:
        centres = np.einsum("tji,tj->ti", camera.rotation, -camera.translation)
        record["unit"] = "metres (scale from the person)"
        record["path_length_m"] = round(float(np.linalg.norm(np.diff(centres, axis=0), axis=1).sum()), 4)
        record["extent_m"] = round(float(np.linalg.norm(centres - centres[0], axis=1).max()), 4)
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path


def run_video(video: Path, out: Path, config: RunConfig | None = None, resume: bool = False, loaded=None) -> RunResult:
    """Detect, fit and export ``video`` (a file, an image folder or one image) into the folder ``out``.

    resume: take the stages that a previous run of the same input with the same options finished, and whose
    outputs are whole, as done (:mod:`monocap.ledger`, ``run_state.json``); redo the rest.
    loaded: the (body model, pose prior) of ``config.body`` when the caller holds them (a batch worker).
    """
    from monocap.detect.people import detect_people, person_id, require_detector
    from monocap.ledger import Ledger, run_key, snapshot
    from monocap.types import Camera, Detections, Motion, Tracks
    from monocap.video import open_video

    start_up, started = process_age(), time.perf_counter()
    config = config or RunConfig()
    require_detector()
    if config.refine is not None and config.refine.depth is not None and not Path(config.refine.depth).is_dir():
        from monocap.errors import FormatError

        raise FormatError(f"{config.refine.depth}: depth folder not found")
    v = open_video(video, fps=config.fps)  # a missing or unreadable video fails here, before anything is written
    model, prior = loaded if loaded is not None else config.body.load()  # and a missing body model or prior here
    load_seconds = time.perf_counter() - started
    out = Path(out)
    ledger = Ledger(out, run_key(video, config), resume)
    written: dict[str, StageResult] = {}
    notes: list[str] = []

    def stage(name: str, fn: Callable[[], Path], restore: Callable[[dict], None] | None = None, memo=dict) -> None:
        """Run ``fn`` (it returns its main file) as stage ``name``, or, where the ledger has it done, take its
        notes and what ``restore`` reads back from its files and ``memo`` instead."""
        done = ledger.done(name)
        if done is not None:
            if restore is not None:
                restore(done.memo)
            notes.extend(done.notes)
            written[name] = StageResult(out / done.memo["path"], done.seconds, reused=True)
            return
        before, first_note, t0 = snapshot(out), len(notes), time.perf_counter()
        path = fn()
        seconds = time.perf_counter() - t0
        written[name] = StageResult(path, seconds)
        rel = Path(path).resolve().relative_to(out.resolve()).as_posix()
        ledger.record(name, before, seconds, notes[first_note:], {"path": rel, **memo()})

    det = tracks = scene_det = main_id = None
    check = None  # with --camera auto the camera check runs on the frames the detector decodes
    if config.camera == "auto":
        from monocap.camera.motion import CameraMotionCheck

        check = CameraMotionCheck(v.image_size, v.num_frames)

    shots = crops = None  # the 3D view's images and the people's thumbnails, from the frames the detector decodes
    if "report" not in config.skip:
        from monocap.export.report import TallestCrops
        from monocap.export.view import FrameImages

        shots, crops = FrameImages(v), TallestCrops()

    def observe(t: int, frame, found) -> None:
        if shots is not None:
            shots.offer(t, frame)
            crops.offer(t, frame, found)
        if check is not None and check.wants(t):
            from monocap.detect.people import people_in_frame

            check.add(frame, *people_in_frame(found, v.image_size))

    def choose(found) -> None:
        nonlocal det, tracks, scene_det, main_id
        tracks = found
        main_id = person_id(tracks, "main" if config.person == "all" else config.person)
        det = tracks.person(main_id)
        scene_det = det  # what the camera stages mask out: every person
        if len(tracks.track_ids) > 1 and tracks.labels is not None:
            scene_det = dataclasses.replace(det, masks=tracks.everyone_masks())

    def detect() -> Path:
        from monocap.video import Beside

        v.save(out / "video")
        with Beside(observe) as beside:  # the view's images, thumbnails and camera check, in a thread beside
            found = detect_people(v, observe=None if shots is None and check is None else beside.submit)
        found.save(out / "tracks")  # before choosing: a wrong --person ID can be looked up (`monocap tracks`)
        choose(found)
        notes.append(
            f"people: {len(tracks.track_ids)} found; fitted: "
            + (
                "every one"
                if config.person == "all"
                else f"person {main_id}" + (" (the main subject)" if main_id == tracks.main else "")
            )
        )
        return det.save(out / "detections")

    stage("detect", detect, lambda memo: choose(Tracks.load(out / "tracks")))
    camera_decision = {"static": "static (not checked: --camera static)", "moving": "moving (--camera moving)"}.get(
        config.camera, ""
    )
    moving = config.camera == "moving"

    def restore_camera(memo: dict) -> None:
        nonlocal camera_decision, moving
        camera_decision, moving = memo["decision"], memo["moving"]

    if check is not None:

        def decide() -> Path:
            nonlocal camera_decision, moving
            if "detect" in written and written["detect"].reused:  # the detector's frames were not seen now
                from monocap.camera.motion import detect_camera_motion

                result = detect_camera_motion(v, det)
            else:
                result = check.result()  # measured on the detector's frames, as they came
            path = out / "camera_check.json"
            path.write_text(json.dumps(result.as_dict(), indent=2) + "\n")
            camera_decision = result.describe()
            moving = not result.static
            notes.append(f"camera: {camera_decision}")
            return path

        stage("camera", decide, restore_camera, lambda: {"decision": camera_decision, "moving": moving})
    track = None
    if moving:
        from monocap.camera.track import CameraTrack, TrackingError

        def follow() -> Path:
            nonlocal track, camera_decision
            path = out / "camera_track.json"
            try:
                track = track_camera_with(v, scene_det, config.fit)
            except TrackingError as err:
                path.write_text(json.dumps({"failed": str(err)}, indent=2) + "\n")
                camera_decision += f"; tracking failed: {err}"
                notes.append(
                    f"warning: the camera moves but could not be tracked ({err}): fitted as a still camera, so "
                    "the camera's motion is in the person's world trajectory"
                )
                return path
            track.save(out / "camera_tracker")  # what a resumed run reads back
            write_track_record(path, track)  # rewritten in metres once the fit has scaled the path
            camera_decision += f"; {track.describe()}"
            notes.append(f"camera track: {track.describe()}")
            if track.untracked_spans:
                notes.append(
                    f"warning: the camera could not be tracked on {int((~track.registered).sum())} frames "
                    f"({track.describe_untracked()}): there the camera's path is not measured, and in held frames "
                    "its motion is in the person's world trajectory"
                )
            if not track.focal_constrained:
                notes.append(
                    f"warning: the camera's motion barely fixes the focal length (+-{100 * track.focal_sigma:.1f}%; "
                    "it slides without turning, or hardly moves): the scene's depth and the world's scale follow "
                    "it; give --intrinsics or --fov if you know them"
                )
            return path

        def restore_track(memo: dict) -> None:
            nonlocal track
            restore_camera(memo)
            track = CameraTrack.load(out / "camera_tracker") if memo["tracked"] else None

        stage("track", follow, restore_track,
              lambda: {"decision": camera_decision, "moving": moving, "tracked": track is not None})  # fmt: skip
    motion = camera = None

    def fit() -> Path:
        nonlocal motion, camera
        motion, camera = fit_detections_with(det, config.fit, model, prior, track)
        write_camera(camera, v, out)
        if track is not None:
            write_track_record(out / "camera_track.json", track, camera)
        return motion.save(out / "motion")

    def restore_fit(memo: dict) -> None:
        nonlocal motion, camera
        motion, camera = Motion.load(out / "motion"), Camera.load(out / "camera")

    stage("fit", fit, restore_fit)
    people = {}  # with --person all: {track id: (detections, motion in the main subject's world)}
    if config.person == "all":

        def fit_people() -> Path:
            nonlocal motion, camera
            from monocap.export.bvh import export_bvh

            motion, camera, fitted, said = fit_people_with(tracks, main_id, (motion, camera), config.fit, model,
                                                           prior, track)  # fmt: skip
            notes.extend(said)
            # the main subject in the shared world (a still camera's ground from everyone's feet)
            write_camera(camera, v, out)
            motion.save(out / "motion")
            for pid, (person_det, person_motion) in fitted.items():
                folder = out / "people" / str(pid)
                person_det.save(folder / "detections")
                person_motion.save(folder / "motion")
                if "bvh" not in config.skip:
                    export_bvh(person_motion, model, folder / "motion.bvh")
                people[pid] = (person_det, person_motion)
            return out / "people"

        def restore_people(memo: dict) -> None:
            nonlocal motion, camera
            motion, camera = Motion.load(out / "motion"), Camera.load(out / "camera")
            for pid in memo["ids"]:
                folder = out / "people" / str(pid)
                people[pid] = (Detections.load(folder / "detections"), Motion.load(folder / "motion"))

        stage("people", fit_people, restore_people, lambda: {"ids": list(people)})
    skip = config.skip
    if "bvh" not in skip:
        from monocap.export.bvh import export_bvh

        stage("bvh", lambda: export_bvh(motion, model, out / "motion.bvh"))
    if "glb" not in skip and not model.has_skin_rig:
        notes.append(f"glb skipped: the {model.name} model's skinning rig is not exported")
    elif "glb" not in skip:
        from monocap.export.gltf import export_glb

        if people:
            stage("glb", lambda: export_glb([m for _, m in people.values()], model, out / "motion.glb", camera,
                                            [str(p) for p in people]))  # fmt: skip
        else:
            stage("glb", lambda: export_glb(motion, model, out / "motion.glb", camera))
    if "overlay" not in skip:
        from monocap.export.overlay import write_overlay

        def draw() -> Path:
            if people:
                keypoints = [d for d, _ in people.values()] if config.draw_keypoints else None
                write_overlay(v, [m for _, m in people.values()], camera, out / "overlay.mp4", model, config.overlay,
                              keypoints, labels=[str(p) for p in people])  # fmt: skip
            else:
                keypoints = det if config.draw_keypoints else None
                write_overlay(v, motion, camera, out / "overlay.mp4", model, config.overlay, keypoints)
            return out / "overlay.mp4"

        stage("overlay", draw)
    if "trajectory" not in skip:
        from monocap.export.overlay import plot_trajectory

        stage("trajectory", lambda: plot_trajectory(motion, out / "trajectory.png", camera=camera))
    metrics = None
    if config.gt is not None:

        def score() -> Path:
            nonlocal metrics
            from monocap.evaluate.motion_eval import evaluate_motion

            metrics = evaluate_motion(motion, config.gt, model if motion.vertices_cam is not None else None)
            path = out / "metrics.json"
            path.write_text(json.dumps(metrics, indent=2) + "\n")
            return path

        def restore_metrics(memo: dict) -> None:
            nonlocal metrics
            metrics = json.loads((out / "metrics.json").read_text())

        stage("metrics", score, restore_metrics)
    if "report" not in skip:
        from monocap.export.report import people_summary, write_report
        from monocap.export.view import view_section

        summary = {
            "video": f"{v.source} ({v.kind}, {v.width}x{v.height}, {v.num_frames} frames at {v.fps:.3f} fps)",
            "person detected": f"{int((det.keypoints[..., 2] > 0).any(axis=1).sum())} of {det.num_frames} frames",
            "fit": ("per-frame" if config.fit.per_frame else "temporal") + f", body model {motion.body_model}",
            "focal length (px)": f"{motion.K[0, 0]:.1f}",
            "camera": camera_decision,
            "outputs": ", ".join(r.path.name for r in written.values()),
        }
        timings = {name: r.seconds for name, r in written.items()}
        stage(
            "report",
            lambda: write_report(
                out / "report.html",
                motion,
                det,
                timings,
                summary,
                metrics,
                camera,
                track,
                people=people_summary(v, tracks, set(people) or {main_id}, crops=crops),
                trajectory_png=out / "trajectory.png" if "trajectory" not in skip else None,
                view=view_section(out, model, shots.result()),
            ),
        )
    if config.refine is not None:
        from monocap.refine.run import refine_run

        stage("refine", lambda: (refine_run(out, out, config.refine), out / "motion.npz")[1])
    if config.reconstruct is not None:
        from monocap.online.run import reconstruct_run

        stage("reconstruct", lambda: (reconstruct_run(out, out / "reconstruct", config.reconstruct),
                                      out / "reconstruct" / "reconstruct.json")[1])  # fmt: skip
    if resume:
        reused = [name for name, r in written.items() if r.reused]
        redone = [name for name, r in written.items() if not r.reused]
        why = f" ({ledger.redo_reason})" if ledger.redo_reason else ""
        notes.insert(0, f"resume: {len(reused)} of {len(written)} stages done before"
                     + (f"; redone from {redone[0]}{why}" if redone else ""))  # fmt: skip
    result = RunResult(written, tuple(notes), load_seconds)
    write_timings(out, result, v.num_frames, start_up, time.perf_counter() - started)
    ledger.finish()
    return result
