"""De-animation: q frames -> physical state (perception) -> PyBullet rollout (physics) -> frames (graphics).

`Deanimator.predict` is the whole method on raw frames, timed part by part, so the
evaluation measures what a user running it on footage would get. The estimator
picks the perception: `ours` (our detector, sub-pixel centres in every buffer
frame, our velocity) or `thesis` (SimpleBlobDetector, flow backtracking at the
centre pixel, velocity from the flow at the centre pixel). The thesis's puts the spin
of rolling without slipping on every sphere; ours (`evaluate.spin: launch`) the spin of
a sphere that has slid since the clip's first frame, launched without spin, and through a
collision seen in the buffer, or off a wall just before it, the state PyBullet carries through
it (`Deanimator.motion`). Both
share the CNN. The thesis takes the
CNN's label; ours weighs the CNN's probabilities by how well each label's intrinsics
(rolling friction, radius, colour) explain the motion, size and colour it measured
(`pipeline.evidence`).
"""

from __future__ import annotations

import copy
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from functools import lru_cache

import cv2
import numpy as np
import torch

from pipeline.camera import Camera
from pipeline.cnn_inputs import flow_boxes, proposal_input
from pipeline.detection import detect
from pipeline.errors import ConfigError
from pipeline.evidence import ACCEL_SD, friction_columns, label_evidence, motion_tells
from pipeline.flow import farneback, gray, spynet_flows
from pipeline.launch import ROLLING, launch_deceleration, launch_speed, launch_spin, still_sliding
from pipeline.metrics import mean_l1
from pipeline.physics import Ball, World, rolling_spin
from pipeline.precision import classifier, for_inference
from pipeline.motion import REPLAY_AGREEMENT, Replay, buffer_motion, fitted_centre
from pipeline.proposals import mean_colour, window_proposals

ESTIMATORS = ("ours", "thesis")
# The parts of our estimator, each switchable in `evaluate` (an ablation): its choices, the thesis's second
# (ours' is the configured one; the ablation switches it to the other).
PARTS = {"detector": ("ours", "thesis"),   # our detector and tracking, or SimpleBlobDetector and flow backtracking
         "velocity": ("buffer", "flow"),   # pipeline.motion.our_velocity, or the backward flow at the centre
         "labels": ("evidence", "cnn"),    # the CNN weighed by pipeline.evidence, or the CNN's own label
         "spin": ("launch", "rolling"),    # Deanimator.motion, or the rolling spin
         "launch": ("known", "unknown"),   # `predict`'s `first` (the frames since the launch without spin) read, or not
         "fit": ("buffer", "last"),        # radius, colour and a rolling centre from every buffer frame, or t+q's
         "calibrate": (True, False),       # renderer_calibration divided out, or the radius and colour as seen
         "decision": ("expected", "map")}  # the rollout of least expected error under the labels' posterior
                                           # (Deanimator.decide), or the most likely labels'
# The label assignments `decide` weighs: each sphere's labels of posterior >= ALTERNATIVE, the CANDIDATES most
# likely joint assignments of those (the most likely always among them).
ALTERNATIVE = 0.1
CANDIDATES = 4
SPINS = PARTS["spin"]
# A sphere the buffer shows leaving a wall that, back along its velocity, it left at most BOUNCE_FRAMES frames
# before t+q: its state before the bounce is fitted in BOUNCE_ITERATIONS steps (`Deanimator.fit_bounces`; the
# val numbers that chose both: experiments/choices.json, "bounce_frames" and "bounce_iterations").
BOUNCE_FRAMES = 4
BOUNCE_ITERATIONS = 6
# The launch spin's braking by rolling friction (`launch_spin`): "posterior", its expectation under the labels'
# posterior; "label", the most likely label's friction; "none", unbraked (the val numbers: experiments/choices.json,
# "spin_braking").
BRAKINGS = ("posterior", "label", "none")
SPIN_BRAKING = "posterior"
# What a sphere whose collision came a frame before the last takes of `Deanimator.fit_through`: "state", its
# velocity and spin where it lands on the last centre; "agreed", its spin there, its velocity only where it lands
# on both centres after the collision; "spin", its spin alone; "none", no fit (the val numbers:
# experiments/choices.json, "through").
THROUGHS = ("state", "agreed", "spin", "none")
THROUGH = "state"
# The velocity at t+q-1 that the one-frame replay through a collision in the last frame starts from: "decelerated",
# the mean velocity over the frame before (c2 - c1) less the half frame of friction that the launch says acts
# (sliding, or once the sphere rolls, rolling); "mean", that mean velocity as it is (the val numbers:
# experiments/choices.json, "replay_start").
REPLAY_STARTS = ("decelerated", "mean")
REPLAY_START = "decelerated"
# A sphere whose buffer shows a collision that the one-frame replay does not carry may have left a wall instead (a
# hop off it that lands in the buffer decelerates it beyond sliding friction): "nearer", `fit_bounces` fits that
# bounce too, and its state is taken where it lands on every centre, nearer the last two than `fit_through`'s;
# "collision", `fit_through`'s alone (the val numbers: experiments/choices.json, "wall_or_collision").
WALL_OR_COLLISIONS = ("nearer", "collision")
WALL_OR_COLLISION = "nearer"
# The spin about the vertical of a sphere that, back along its velocity, left a wall more than BOUNCE_FRAMES
# frames before t+q (and after its launch): the wall's friction spins it about the vertical, up to its rolling
# spin (~14 rad/s at 1 m/s), which no frame shows and spinning friction slows by only ~0.17 rad/s a frame
# (2.5 mu_s g / r^2 at r 0.07 m, 30 fps), and it turns the sphere's next bounce. "replay": the bounce played
# in PyBullet from the velocity before it that restitution says, on to t+q (`Deanimator.wall_spins`); "none":
# no spin about the vertical (the val numbers: experiments/choices.json, "wall_spin").
WALL_SPINS = ("replay", "none")
WALL_SPIN = "replay"
WALL_ITERATIONS = 1
# A wall bounce so soon after the launch that `fit_bounces` and `wall_spins` would start playing it before the
# launch (ceil(tau) + 1 frames before t+q, tau the frames since the bounce): "skip", not played (the sphere keeps
# the launch spin of one that met nothing); "launch", played from the launch itself, where the sphere has no spin
# (one launched near a wall, heading for it). On val, "launch" lowers the vertical spin error in every setting
# but not the step-20 error (experiments/choices.json, "early_bounce").
EARLY_BOUNCES = ("skip", "launch")
EARLY_BOUNCE = "skip"
# The velocity at t+q of a sphere that slid inside the buffer's last two frames since its launch without spin:
# the buffer's (pipeline.motion.our_velocity: the slope at t+q of the quadratic through the three centres, which
# has no kink where the sphere starts rolling between them), or the launch's (`Deanimator.launch_velocity`):
# "rolled", where it starts rolling by t+q; "slid", also where it slides on; "none", never. Taken where the second
# difference is the launch's within LAUNCH_AGREEMENT px/frame^2 (three times the noise the evidence expects of it:
# the sphere met nothing since). On val both lower the step-1 position error, every setting together, by 0.006 px
# (the interval excludes zero) and leave the step-20 error's interval across zero, so the rule keeps "none"
# (experiments/choices.json, "launch_velocity").
LAUNCH_VELOCITIES = ("rolled", "slid", "none")
LAUNCH_VELOCITY = "none"
LAUNCH_AGREEMENT = 3 * ACCEL_SD
# The spin about the vertical that a sphere carried through a wall bounce in the buffer's last frame (the one-frame
# replay) has before it, which no frame shows and the launch puts at zero: "fitted", the one that lands it where it
# was seen along the wall (`Deanimator.fit_wall_spin`: the wall's friction turns it into velocity along the wall);
# "none", the launch's; "before", fitted before the replay is checked against the centre seen, so that a sphere
# whose spin alone puts it off that centre is carried too. On val "fitted" lowers the step-1 error, every setting
# together, by 0.004 [0.000, 0.011] px and the step-20 error by 0.12 [-0.02, 0.32] px, across zero; "before" is
# "fitted" but in one mass_friction window, where the sphere it carries leaves `fit_through` one fewer to fit
# (step 1 0.001 [-0.008, 0.010], step 20 0.08 [-0.08, 0.29] px lower than "none"); so the rule keeps "none"
# (experiments/choices.json, "bounce_spin").
BOUNCE_SPINS = ("fitted", "before", "none")
BOUNCE_SPIN = "none"
# The velocity at t+q-1 that the one-frame replay carries a sphere through a collision in the last frame from:
# "fitted", the one nearest the buffer's that lands it on the centre seen at t+q (`Deanimator.fit_replay`: where
# in a physics step the contact falls changes the velocity it leaves, so a start a fraction of a pixel off can
# leave it far off); "none", the buffer's as it is (the val numbers: experiments/choices.json, "replay_fit").
REPLAY_FITS = ("fitted", "none")
REPLAY_FIT = "none"
REPLAY_ITERATIONS = 4
# The height at t+q of a sphere whose velocity there a replay gives (through a collision in the buffer, or a wall
# bounce `fit_bounces` fits): a wall bounce with spin can lift a sphere off the floor for a few frames, which a
# top view barely shows, and the replay carries that hop with it (its vertical velocity too). "replay": the
# replay's height, the seen centre back-projected onto it; "ground": on the floor, with the replay's vertical
# velocity. On val "replay" lowers the step-1 error, every setting together, by 0.006 [-0.001, 0.013] px and the
# step-20 error by 0.06 [-0.02, 0.20] px, both across zero, so the rule keeps "ground" (experiments/choices.json,
# "replay_height").
REPLAY_HEIGHTS = ("replay", "ground")
REPLAY_HEIGHT = "ground"


def bounce_start(tau: float, launched: float, least: int = 1) -> int | None:
    """The frames before t+q to play a bounce `tau` frames back from: ceil(tau) + 1 (at least `least`), or the
    launch, `launched` frames back, where that would precede it (EARLY_BOUNCE); None where the bounce precedes
    the launch (the path back along the velocity met something else), or where EARLY_BOUNCE skips the bounce."""
    if (EARLY_BOUNCE == "skip" and tau + 2 >= launched) or tau >= launched:
        return None
    start = max(int(np.ceil(tau)) + 1, least)
    return min(start, int(round(launched))) if np.isfinite(launched) else start


@dataclass
class Prediction:
    circles: np.ndarray       # (q, N, 3) proposals in the buffer frames (pixels)
    colours: np.ndarray       # (N, 3) in [0, 1]
    velocity_px: np.ndarray   # (N, 2) at t+q, pixels per frame
    labels: np.ndarray        # (N,) the estimator's labels
    cnn_labels: np.ndarray    # (N,) the CNN's own argmax (the thesis's estimator's labels)
    probs: np.ndarray         # (N, labels) the estimator's label probabilities (the thesis's: the CNN's)
    balls: list[Ball]         # recovered intrinsics
    states: np.ndarray        # (steps + 1, N, 13) world states from t+q on
    told: np.ndarray | None = None  # (N,) ours: whether the motion tells the frictions apart (motion_tells)
    timings: dict = field(default_factory=dict)  # seconds: flow, detection, cnn, physics (ours: flow overlaps detection)
    elapsed: float = 0.0      # seconds, wall time of the whole prediction


def inference_threads(n: int) -> None:
    """Threads for de-animating, process-wide: torch's intra-op pool gets n; OpenCV none of its own.

    On 256 px frames OpenCV's parallel loops gain nothing, and its pool's threads competed with
    the Farnebäck pairs that already run one per core (`start_flows`): on this 2-core machine
    the flows and detection of ours took 10.7 ms a window with them and 8.9 ms without.
    """
    torch.set_num_threads(n)
    cv2.setNumThreads(1)


@lru_cache(maxsize=1)
def _threads() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=os.cpu_count() or 1)


def start_flows(frames: list[np.ndarray], method: str, flow_params: dict, model=None, forward=(), backward=()):
    """Start the flows between consecutive buffer frames; returns a call that waits for them:
    ({i: flow i -> i+1} for i in forward, {i: flow i+1 -> i} for i in backward).

    Farnebäck runs on the worker threads, one pair per core (OpenCV's Farnebäck is single-threaded
    and frees the GIL), so the caller can work meanwhile. SpyNet runs when collected, on the calling
    thread: torch's intra-op pool belongs to it, and from a worker thread SpyNet and the CNN after
    it ran ~1.5x slower. Collected with boxes (`spynet_flows`), SpyNet's flows are exact only inside
    them; Farnebäck's are whole.
    """
    g = gray(np.stack(frames))
    pairs = [(g[i], g[i + 1]) for i in forward] + [(g[i + 1], g[i]) for i in backward]
    if method == "farneback":
        jobs = [_threads().submit(farneback, a, b, flow_params["farneback"]) for a, b in pairs]
        run = lambda boxes: [job.result() for job in jobs]  # noqa: E731
    else:
        scale = float(flow_params["spynet"]["scale"])
        run = lambda boxes: list(spynet_flows(model, np.stack([a for a, _ in pairs]),  # noqa: E731
                                              np.stack([b for _, b in pairs]), scale, boxes=boxes)) if pairs else []

    def collect(boxes=None):
        flows = run(boxes)
        return dict(zip(forward, flows[:len(forward)])), dict(zip(backward, flows[len(forward):]))
    return collect


CALIBRATION_GREY = 0.5     # the albedo of the calibration spheres: mid-range, so no channel clips
CALIBRATION_POSES = 64     # orientations and pixel phases drawn: the silhouette depends on both (+-0.03 px)


def renderer_calibration(camera: Camera, world: dict, fps: int, segments: int) -> tuple[float, np.ndarray]:
    """What the renderer does to a sphere, measured on spheres of every radius of the world that it draws at
    the floor's centre in CALIBRATION_POSES random orientations: (the detected radius over the true one, the
    mean colour over the albedo (3,)), averaged.

    A tessellated sphere's silhouette is a polygon inside its circle, so our detector finds it ~0.4% small
    (0.05-0.09 px here, more or less as the mesh is turned); the light shades its pixels to ~0.8 of its albedo
    on average, so the mean colour inside the circle, drawn again by the renderer, comes out darker twice.
    Dividing them out recovers the sphere itself: its radius, and the colour the renderer should be given.
    """
    radii = np.array(sorted({float(r) for r in world["radii"]}))
    xs = (np.arange(len(radii)) - (len(radii) - 1) / 2) * 2.5 * radii.max()
    balls = [Ball(label=0, color=(CALIBRATION_GREY,) * 3, radius=float(r), mass=1.0, rolling_friction=0.0,
                  lateral_friction=0.0, spinning_friction=0.0, restitution=0.0) for r in radii]
    rng = np.random.default_rng(0)
    turns = rng.normal(size=(CALIBRATION_POSES, len(radii), 4))
    shifts = rng.uniform(-1, 1, size=(CALIBRATION_POSES, len(radii), 2)) / camera.pixels_per_metre  # a pixel's phase
    ratios, colours = [], []
    with World(world, camera, balls, fps, segments) as sim:
        for turn, shift in zip(turns / np.linalg.norm(turns, axis=-1, keepdims=True), shifts):  # random rotations
            positions = np.column_stack([xs + shift[:, 0], shift[:, 1], radii])
            true = np.column_stack([camera.project(positions), camera.sphere_radius_px(radii)])
            sim.reset(positions, np.zeros_like(positions), orientations=turn)
            frame = sim.render()[0]
            found = detect(frame)
            nearest = np.array([found[np.argmin(np.hypot(*(found[:, :2] - c[:2]).T))] for c in true])
            ratios += (nearest[:, 2] / true[:, 2]).tolist()
            colours.append(mean_colour(frame, nearest))
    return float(np.mean(ratios)), np.concatenate(colours).mean(axis=0) / CALIBRATION_GREY


def estimator_parts(estimator: str, evaluate: dict) -> dict:
    """{part: choice} of an estimator: ours' from `evaluate` (each refused in one line unless PARTS offers it),
    the thesis's its own."""
    if estimator != "ours":
        return {part: choices[1] for part, choices in PARTS.items()}
    for part, choices in PARTS.items():
        if part not in evaluate or evaluate[part] not in choices:
            got = repr(evaluate[part]) if part in evaluate else "nothing"
            raise ConfigError(f"evaluate.{part}: expected one of {', '.join(map(str, choices))}, got {got}")
    return {part: evaluate[part] for part in PARTS}


def check_choices() -> None:
    """ValueError naming a module choice of `Deanimator.motion` set (by a sweep) to none of its choices."""
    for name, value, choices in (("SPIN_BRAKING", SPIN_BRAKING, BRAKINGS), ("THROUGH", THROUGH, THROUGHS),
                                 ("REPLAY_START", REPLAY_START, REPLAY_STARTS), ("WALL_SPIN", WALL_SPIN, WALL_SPINS),
                                 ("WALL_OR_COLLISION", WALL_OR_COLLISION, WALL_OR_COLLISIONS),
                                 ("EARLY_BOUNCE", EARLY_BOUNCE, EARLY_BOUNCES),
                                 ("LAUNCH_VELOCITY", LAUNCH_VELOCITY, LAUNCH_VELOCITIES),
                                 ("BOUNCE_SPIN", BOUNCE_SPIN, BOUNCE_SPINS), ("REPLAY_FIT", REPLAY_FIT, REPLAY_FITS),
                                 ("REPLAY_HEIGHT", REPLAY_HEIGHT, REPLAY_HEIGHTS)):
        if value not in choices:
            raise ValueError(f"pipeline.deanimate.{name}: {value!r}; expected one of {', '.join(choices)}")


class Deanimator:
    def __init__(self, cnn, meta: dict, params: dict, camera: Camera, fps: int, flow: str, estimator: str,
                 spynet=None):
        check_choices()
        precision = params["evaluate"]["precision"]
        self.cnn = classifier(cnn, precision)
        self.spynet = for_inference(copy.deepcopy(spynet), precision) if spynet is not None else None
        self.meta, self.params = meta, params
        # Ours' CNN reads flow only under its proposals, so in float32 SpyNet refines only there
        # (flow_boxes; ours' two pairs 35.0 -> 29.7 ms here). In bfloat16 the whole level is faster
        # (13.1 against 15.2 ms: its kernels cost per call, not per pixel).
        self.boxes = spynet is not None and precision == "float32"
        self.camera, self.fps, self.flow = camera, fps, flow
        self.world = params["world"]
        self.parts = estimator_parts(estimator, params["evaluate"])
        self.replay = (Replay(camera, self.world, fps, [row["rolling_friction"] for row in meta["labels"]])
                       if estimator == "ours" else None)  # the physics our velocity, labels and spin know
        # ours: the sphere's own radius and colour, not its rendered silhouette's and shading's (the thesis: as seen)
        self.calibration = (renderer_calibration(camera, self.world, fps, int(params["camera"]["sphere_segments"]))
                            if self.parts["calibrate"] else None)

    def balls(self, labels: np.ndarray, radii_m: np.ndarray, colours: np.ndarray) -> list[Ball]:
        table = self.meta["labels"]
        w = self.world
        return [Ball(label=int(lab), color=tuple(float(c) for c in col), radius=float(r),
                     mass=float(table[int(lab)]["mass"]), rolling_friction=float(table[int(lab)]["rolling_friction"]),
                     lateral_friction=float(w["lateral_friction"]), spinning_friction=float(w["spinning_friction"]),
                     restitution=float(w["restitution"]))
                for lab, r, col in zip(labels, radii_m, colours)]

    def relabel(self, ball: Ball, label: int) -> Ball:
        """The same sphere with the intrinsics of another label (mass, rolling friction)."""
        row = self.meta["labels"][int(label)]
        return replace(ball, label=int(label), mass=float(row["mass"]), rolling_friction=float(row["rolling_friction"]))

    def cnn_inputs(self, frames, forward, circles) -> np.ndarray:
        """(N, C, size, size) what the CNN reads of each proposal."""
        kind, crop, size = self.meta["kind"], int(self.meta["crop"]), int(self.meta["size"])
        return np.stack([proposal_input(frames, forward, circles[:, k], kind, crop, size)
                         for k in range(circles.shape[1])]) if circles.shape[1] else None

    def probabilities(self, x: np.ndarray | None) -> np.ndarray:
        """(N, labels) the CNN's probabilities of inputs x (None: no proposals)."""
        if x is None:
            return np.zeros((0, len(self.meta["labels"])))
        with torch.inference_mode():
            return torch.softmax(self.cnn(torch.from_numpy(x)).double(), 1).numpy()

    def classify(self, frames, forward, circles) -> np.ndarray:
        """(N, labels) the CNN's probabilities."""
        return self.probabilities(self.cnn_inputs(frames, forward, circles))

    def label(self, probs: np.ndarray, circles: np.ndarray, colours: np.ndarray,
              first: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The estimator's labels (N,) and their probabilities (N, labels) from the CNN's probabilities, the
        buffer circles (q, N, 3) and the colours (N, 3): the thesis's takes the CNN's; ours weighs each label
        by how well its intrinsics explain the motion, the size and the colour (pipeline.evidence), the motion
        since the launch too where `first` (as in `predict`) says when that was. Third, ours' `motion_tells` of
        that motion (N,), which the report splits the labels by (the thesis's: None)."""
        if self.parts["labels"] == "cnn":
            return probs.argmax(1), probs, None
        launched = None if first is None else first + len(circles) - 1  # frames from the launch to t+q
        motion, appearance = label_evidence(circles, colours, self.meta["labels"], self.replay, self.camera, launched)
        weights = probs * (motion * appearance)  # each label's likelihood weighs the CNN
        return weights.argmax(1), weights / np.maximum(weights.sum(1, keepdims=True), 1e-300), motion_tells(motion)

    def launch_velocity(self, circles: np.ndarray, velocity_px: np.ndarray, first: int | None,
                        posterior: np.ndarray) -> np.ndarray:
        """velocity_px (N, 2), where LAUNCH_VELOCITY says, the launch's speed at t+q (`launch_speed`, its
        expectation under the labels' posterior (N, labels)) along the motion: for the spheres that the launch
        without spin, `first` (as in `predict`), says slid inside the last two frames ("rolled": and rolled by
        t+q), whose second difference there is the launch's (within LAUNCH_AGREEMENT, the most likely label's)."""
        q = len(circles)
        if LAUNCH_VELOCITY == "none" or first is None or q < 3 or not len(velocity_px):
            return velocity_px
        launched, slide = float(first + q - 1), self.replay.sliding  # frames from the launch to t+q
        m = buffer_motion(circles[..., :2])
        columns = friction_columns(self.meta["labels"], self.replay)
        decel = self.replay.rolling_decelerations(circles[-1, :, 2])[:, columns]  # (N, labels)
        speed, slid, rolled = launch_speed(m.speed, launched, slide, decel)
        likeliest = (np.arange(len(m.speed)), posterior.argmax(1))
        agree = np.abs(m.seen - launch_deceleration(m.speed, launched, slide, decel)[likeliest]) <= LAUNCH_AGREEMENT
        taken = (agree & slid[likeliest] & (rolled[likeliest] | (LAUNCH_VELOCITY == "slid"))
                 & (m.size[:, 0] <= self.replay.collision))
        return np.where(taken[:, None], (posterior * speed).sum(axis=1)[:, None] * m.along, velocity_px)

    def rollout(self, balls, positions, velocities, spins, steps: int, render_steps=(), orientations=None):
        """World states (steps + 1, N, 13) from the given state, and {step: rendered frame} for render_steps."""
        states, frames = [], {}
        if not balls:
            blank = np.full((self.camera.height, self.camera.width, 3), 255, np.uint8)
            return np.zeros((steps + 1, 0, 13)), {k: blank for k in render_steps}
        segments = int(self.params["camera"]["sphere_segments"]) if render_steps else 0  # no meshes unless drawn
        with World(self.world, self.camera, balls, self.fps, segments) as sim:
            sim.reset(positions, velocities, spins, orientations)
            for k in range(steps + 1):
                if k:
                    sim.step_frame()
                states.append(sim.state())
                if k in render_steps:
                    frames[k] = sim.render()[0]
        return np.stack(states), frames

    def motion(self, circles: np.ndarray, balls: list[Ball], velocities: np.ndarray, first: int | None,
               posterior: np.ndarray | None = None):
        """(velocities, spins), each (N, 3), and the centres' heights (N,) m at t+q (the radius, on the floor,
        but where REPLAY_HEIGHT takes a replay's). The thesis's: the velocities given and the rolling spin.
        Ours: `launch_spin` (the rolling spin where the launch is unknown, `first` None), but the rolling spin
        where the buffer shows rolling already; and for a sphere whose buffer shows a collision in its last
        frame (the second difference beyond what friction makes, `Replay.collision`; the replayed centre within
        REPLAY_AGREEMENT of the seen one), the velocity and spin that a frame of PyBullet from t+q-1 carries
        through it, with the labels' masses (a wall reverses the velocity, not the spin; BOUNCE_SPIN "fitted": with
        the spin about the vertical before a wall that `fit_wall_spin` finds, "before": found before that check;
        REPLAY_FIT "fitted": from the velocity that `fit_replay` finds); for one whose collision came a frame
        earlier, the state that `fit_through` finds (or `fit_bounces`' where it lands nearer, WALL_OR_COLLISION);
        for one leaving a wall it hit before the buffer, the spin (and where it lands on the buffer, the velocity)
        that `fit_bounces` finds. The val numbers of each (`spin`, `bounce_frames`,
        `bounce_iterations`, `wall_or_collision`) are in experiments/choices.json.
        posterior (N, labels): the labels' (SPIN_BRAKING "posterior": the launch spin's braking by rolling
        friction is its expectation under it, so an uncertain label brakes a spin by less than the whole of
        either friction); None: the balls' own frictions."""
        radii = np.array([b.radius for b in balls])
        heights = radii.copy()
        if self.parts["spin"] == "rolling" or not len(balls):
            return velocities, rolling_spin(velocities, radii), heights
        q, sliding = len(circles), float(self.world["lateral_friction"]) * float(self.world["gravity"])
        last = np.inf if first is None else (first + q - 1) / self.fps  # seconds since the launch at t+q
        if SPIN_BRAKING == "posterior" and posterior is not None:
            frictions = posterior @ np.array([float(row["rolling_friction"]) for row in self.meta["labels"]])
        else:
            frictions = np.array([b.rolling_friction for b in balls]) * (SPIN_BRAKING != "none")
        braking = frictions * float(self.world["gravity"]) / radii
        spins = launch_spin(velocities, radii, last, sliding, braking)
        if q < 3:
            return velocities, spins, heights
        centres, size = circles[..., :2], buffer_motion(circles[..., :2]).size[:, 0]
        seen_rolling = self.replay.rolling(size, self.replay.rolling_decelerations(circles[-1, :, 2]))
        spins[seen_rolling] = rolling_spin(velocities, radii)[seen_rolling]
        collided = size > self.replay.collision
        carried = np.zeros(len(balls), bool)
        through = np.full(len(balls), np.inf)  # fit_through's L1 residual at the last two centres
        if collided.any():
            cam, before = self.camera, centres[-2]
            v = cam.velocity_to_world(before, before - centres[-3], radii, self.fps)  # at t+q-1.5
            if REPLAY_START == "decelerated":  # friction's half frame to t+q-1, along the motion
                speed = np.maximum(np.linalg.norm(v[:, :2], axis=1), 1e-12)
                slides = ~seen_rolling & still_sliding(speed, last - 1.5 / self.fps, sliding, braking)
                decel = np.where(slides, sliding, ROLLING * braking)
                v = v * np.maximum(0.0, 1.0 - 0.5 * decel / self.fps / speed)[:, None]
            start, start_spins = cam.sphere_centre(before, radii), launch_spin(v, radii, last - 1 / self.fps,
                                                                               sliding, braking)
            states, _ = self.rollout(balls, start, v, start_spins, 1)
            if BOUNCE_SPIN == "before":
                states = self.fit_wall_spin(states, balls, start, v, start_spins, centres[-1], collided)
            carried = collided & (np.abs(cam.project(states[1, :, 0:3]) - centres[-1]).sum(axis=1) <= REPLAY_AGREEMENT)
            if REPLAY_FIT == "fitted" and carried.any():
                states, v = self.fit_replay(balls, start, v, centres[-1], carried, last - 1 / self.fps, sliding,
                                            braking)
                start_spins = launch_spin(v, radii, last - 1 / self.fps, sliding, braking)
            if BOUNCE_SPIN == "fitted":
                states = self.fit_wall_spin(states, balls, start, v, start_spins, centres[-1], carried)
            velocities = np.where(carried[:, None], states[1, :, 7:10], velocities)
            spins[carried] = states[1, carried, 10:13]
            heights[carried] = states[1, carried, 2]
            earlier = collided & ~carried  # a collision between t+q-2 and t+q-1 (or one the replay missed)
            if earlier.any() and THROUGH != "none":
                end, landed, agreed, through = self.fit_through(centres[-3:], balls, earlier, last - 2 / self.fps,
                                                                sliding, braking)
                taken = {"state": landed, "agreed": agreed, "spin": np.zeros_like(landed)}[THROUGH]
                velocities = np.where(taken[:, None], end[:, 7:10], velocities)
                spins[landed] = end[landed, 10:13]
                heights[taken] = end[taken, 2]
        bounced = np.zeros(len(balls), bool)
        if BOUNCE_FRAMES:
            refit = ~carried if WALL_OR_COLLISION == "nearer" else ~collided
            v, s, z, bounced, on_centres, residual = self.fit_bounces(centres[-3:], balls, velocities, refit, last,
                                                                      sliding, braking)
            bounced &= ~collided | (on_centres & (residual < through))
            velocities = np.where(bounced[:, None], v, velocities)
            spins[bounced] = s[bounced]
            heights[bounced & on_centres] = z[bounced & on_centres]
        if WALL_SPIN == "replay":
            z, off = self.wall_spins(centres[-1], balls, velocities, ~collided & ~bounced, last, sliding, braking)
            spins[off, 2] = z[off]
        if REPLAY_HEIGHT == "ground":
            heights = radii
        return velocities, spins, heights

    def fit_wall_spin(self, states, balls, positions, velocities, spins, seen: np.ndarray, which: np.ndarray,
                      step: float = 10.0):
        """The one-frame replay `states` (2, N, 13) from t+q-1 (from `positions`, `velocities`, `spins`), where
        for the spheres `which` that it bounces off one wall the spin about the vertical before the bounce is the
        one that lands them where they were seen along that wall at t+q (`seen` (N, 2) px): the wall's friction
        turns that spin into velocity along it, the landing moves linearly with it (~0.05 px per rad/s here), so
        one secant step of `step` rad/s finds it, within the rolling spin either way. A sphere keeps the replay
        as it was where the fitted one lands no nearer (L1)."""
        half = float(self.world["box_size"]) / 2
        radii = np.array([b.radius for b in balls])
        flipped = np.sign(states[1, :, 7:9]) != np.sign(velocities[:, :2])
        near = half - np.abs(states[1, :, 0:2]) - radii[:, None] < np.abs(velocities[:, :2]) / self.fps + 0.01
        idx = np.flatnonzero(which & ((flipped & near).sum(axis=1) == 1) & (flipped.sum(axis=1) == 1))
        if not len(idx):
            return states
        along = np.argmin(flipped[idx], axis=1)  # the axis the wall does not reverse
        rows = np.arange(len(idx))

        def played(dz):
            s = spins.copy()
            s[idx, 2] += dz
            return self.rollout(balls, positions, velocities, s, 1)[0]

        base = self.camera.project(states[1, idx, 0:3])[rows, along]
        slope = (self.camera.project(played(step)[1, idx, 0:3])[rows, along] - base) / step
        moves = np.abs(slope) > 1e-3  # px per rad/s
        dz = np.where(moves, (seen[idx, along] - base) / np.where(moves, slope, 1.0), 0.0)
        cap = np.linalg.norm(velocities[idx, :2], axis=1) / radii[idx]
        fitted = played(np.clip(dz, -cap, cap))
        off = lambda st: np.abs(self.camera.project(st[1, idx, 0:3]) - seen[idx]).sum(axis=1)  # noqa: E731
        out = states.copy()
        nearer = idx[off(fitted) < off(states)]
        out[:, nearer] = fitted[:, nearer]
        return out

    def fit_replay(self, balls, positions, velocities, seen: np.ndarray, which: np.ndarray, elapsed: float,
                   sliding: float, braking: np.ndarray, h: float = 1e-3):
        """The one-frame replay (2, N, 13) from `positions` at `velocities` (N, 3) at t+q-1 (launch spins,
        `elapsed` seconds after the launch), where for the spheres `which` it carried through a collision their
        velocities there are fitted so that the replay lands them on the centres `seen` (N, 2) at t+q and stays
        near the ones given: each pixel of landing weighs as much as a pixel per frame of velocity (Gauss-Newton
        on forward differences of `h` m/s, REPLAY_ITERATIONS steps, each kept only where the cost falls, else
        halved back). Every play is in one world, whose contacts carry over from the play before (as in
        `fit_through`): the first replays the start given. Returns the replay's states and the velocities (N, 3)
        it started from."""
        cam, fps = self.camera, self.fps
        radii = np.array([b.radius for b in balls])
        idx = np.flatnonzero(which)
        scale = cam.pixels_per_metre / fps  # m/s -> px/frame
        x0 = velocities[idx, :2].ravel()

        with World(self.world, cam, balls, fps, 0) as sim:
            def play(x):
                v = velocities.copy()
                v[idx, :2] = x.reshape(-1, 2)
                sim.reset(positions, v, launch_spin(v, radii, elapsed, sliding, braking))
                begin = sim.state()
                sim.step_frame()
                end = sim.state()
                off = np.concatenate([(cam.project(end[idx, 0:3]) - seen[idx]).ravel(), (x - x0) * scale])
                return off, np.stack([begin, end]), v

            best = play(x0)
            x, step = x0, None
            for _ in range(REPLAY_ITERATIONS):
                if step is None:  # a new linearisation at the best start
                    J = np.stack([(play(x + h * e)[0] - best[0]) / h for e in np.eye(len(x))], axis=1)
                    step = np.clip(np.linalg.lstsq(J, -best[0], rcond=None)[0], -0.2, 0.2)
                trial = play(x + step)
                if (trial[0] ** 2).sum() < (best[0] ** 2).sum():
                    best, x, step = trial, x + step, None
                else:
                    step = step / 2
        return best[1], best[2]

    def last_wall(self, at: np.ndarray, velocity: np.ndarray, radius: float):
        """Where a sphere at `at` (3,) m, of `radius`, moving at `velocity` (3,) m/s, left a wall, back along its
        velocity: (frames before now, at least 0; the wall's axis; the centre there), or None for a sphere that
        moves towards no wall."""
        half, fps = float(self.world["box_size"]) / 2, self.fps
        left = [((half - radius - sign * at[axis]) / (-sign * velocity[axis]) * fps, axis, sign)
                for axis in (0, 1) for sign in (-1.0, 1.0) if sign * velocity[axis] < 0]
        if not left:
            return None
        tau, axis, sign = min(left)
        tau = max(tau, 0.0)
        contact = at - velocity * tau / fps
        contact[axis] = sign * (half - radius)
        return tau, axis, contact

    def wall_spins(self, centre: np.ndarray, balls, velocities: np.ndarray, which: np.ndarray, elapsed: float,
                   sliding: float, braking: np.ndarray):
        """For spheres `which` (centres at t+q (N, 2), velocities (N, 3)) that, back along their velocities, left
        a wall more than BOUNCE_FRAMES frames before t+q and after their launch (`elapsed` seconds before it): the
        spin about the vertical that the bounce leaves them at t+q. Each is played in PyBullet (`World(apart=True)`)
        from m frames back, m the bounce's frame count + 1, with the velocity before the bounce of a sphere rolling
        again after it (its normal speed (5 e - 2) / 7 of the one before) and the launch spin, on to t+q; then
        WALL_ITERATIONS times again, that velocity rescaled per axis by how far the one played at t+q falls
        short of the one seen. Returns the spins (N,) and which spheres were played."""
        cam, fps, w = self.camera, self.fps, self.world
        radii = np.array([b.radius for b in balls])
        e = float(w["restitution"])
        at = cam.sphere_centre(centre, radii)
        out, played = np.zeros(len(balls)), np.zeros(len(balls), bool)
        if not np.isfinite(elapsed):  # the launch unknown: every path back meets a wall
            return out, played
        starts = []  # (sphere, frames back, frames from the bounce, the centre there, velocity before it)
        for i in np.flatnonzero(which):
            wall = self.last_wall(at[i], velocities[i], radii[i])
            if wall is None:
                continue
            tau, axis, contact = wall
            m = bounce_start(tau, elapsed * fps)
            if tau <= BOUNCE_FRAMES or m is None:
                continue
            before = velocities[i].copy()
            before[axis] *= -7 / (5 * e - 2)
            starts.append((i, m, tau, contact, before))
        if not starts:
            return out, played
        idx = np.array([i for i, _, _, _, _ in starts])
        frames = np.array([m for _, m, _, _, _ in starts])
        back = (frames - np.array([tau for _, _, tau, _, _ in starts])) / fps  # seconds from the start to the bounce
        contact = np.array([c for _, _, _, c, _ in starts])
        before = np.array([v for _, _, _, _, v in starts])
        before[:, 2] = 0.0
        seen = velocities[idx, :2]
        with World(w, cam, [balls[i] for i in idx], fps, 0, apart=True) as sim:
            for it in range(WALL_ITERATIONS + 1):
                pos = contact - before * back[:, None]
                pos[:, 2] = radii[idx]
                sim.reset(pos, before, launch_spin(before, radii[idx], elapsed - frames / fps, sliding, braking[idx]))
                end = np.zeros((len(idx), 13))
                for k in range(1, frames.max() + 1):
                    sim.step_frame()
                    if (frames == k).any():
                        end[frames == k] = sim.state()[frames == k]
                if it < WALL_ITERATIONS:
                    # the wall's friction and the slide back into rolling slow the sphere: scale the velocity
                    # before the bounce, per axis, by how far the one played falls short of the one seen
                    played_v = end[:, 7:9]
                    moving = np.abs(played_v) > 1e-6
                    ratio = np.where(moving, seen / np.where(moving, played_v, 1.0), 1.0)
                    before[:, :2] *= np.clip(ratio, 0.5, 2.0)
        out[idx] = end[:, 12]
        played[idx] = True
        return out, played

    def fit_bounces(self, centres: np.ndarray, balls, velocities: np.ndarray, which: np.ndarray, elapsed: float,
                    sliding: float, braking: np.ndarray):
        """For spheres `which` whose last three centres (3, N, 2) may show them leaving a wall that, back along
        their velocities (N, 3), they left within BOUNCE_FRAMES frames of the last (and after the launch, `elapsed`
        seconds before it): a wall reverses the velocity but not the spin, so they may still slide, or hop, which
        a top view does not show. Their state m frames back (m the bounce's frame count + 1, at least 3:
        position, velocity, the launch spin) is fitted so that, played through the
        bounce in PyBullet, it lands on the three centres: Gauss-Newton on forward differences, from the better
        of the two velocities before the bounce that restitution says (the normal speed seen is e, or once the
        sphere rolls again (5 e - 2) / 7, of the one before), each step kept only where it lands nearer, every
        hypothesis a sphere of one world (`World(apart=True)`). The velocity a bounce leaves depends on where
        in a physics step the contact falls, its spin much less (starts 2 mm apart in a test: velocities after
        it up to 35% apart, spins 3%): the fit's spin
        is taken wherever it bounces off that wall, its velocity only where it lands within REPLAY_AGREEMENT of
        every centre. Returns the velocities and spins (N, 3) and the heights (N,) at the last frame, which
        spheres bounced, which of them landed and their L1 residuals (pixels, inf where none bounced) at the last
        two centres."""
        cam, fps, w = self.camera, self.fps, self.world
        radii = np.array([b.radius for b in balls])
        e = float(w["restitution"])
        out_v, out_s, ok = velocities.copy(), np.zeros((len(balls), 3)), np.zeros(len(balls), bool)
        out_z = radii.copy()
        landed, residual = np.zeros(len(balls), bool), np.full(len(balls), np.inf)
        at = cam.sphere_centre(centres[-1], radii)
        fits = []  # (sphere, frames back, wall axis, start guesses: position and velocity (4,))
        for i in np.flatnonzero(which):
            wall = self.last_wall(at[i], velocities[i], radii[i])
            if wall is None:
                continue
            tau, axis, contact = wall
            m = bounce_start(tau, elapsed * fps, 3)
            if tau > BOUNCE_FRAMES or m is None:
                continue
            guesses = []
            for factor in (1 / e, 7 / (5 * e - 2)):  # the normal speed after the bounce, or once rolling again
                before = velocities[i].copy()
                before[axis] *= -factor
                guesses.append(np.r_[(contact - before * (m - tau) / fps)[:2], before[:2]])
            fits.append((i, m, axis, guesses))
        if not fits:
            return out_v, out_s, out_z, ok, landed, residual
        seen = [centres[:, i].ravel() for i, _, _, _ in fits]
        frames = max(m for _, m, _, _ in fits)
        per = 5  # a fit's spheres in the world: its two guesses, or x and its four forward differences

        def play(sim, rows):
            """(per * fits, frames + 1, 13): each fit's `per` starts x (4,), played from its m frames back."""
            idx = np.repeat([i for i, _, _, _ in fits], per)
            xs = np.array([x for f in range(len(fits)) for x in (rows[f] + [rows[f][-1]] * per)[:per]])
            pos = np.column_stack([xs[:, :2], radii[idx]])
            vel = np.column_stack([xs[:, 2:], np.zeros(len(xs))])
            back = elapsed - np.repeat([m for _, m, _, _ in fits], per) / fps  # seconds since the launch
            sim.reset(pos, vel, launch_spin(vel, radii[idx], back, sliding, braking[idx]))
            states = [sim.state()]
            for _ in range(frames):
                sim.step_frame()
                states.append(sim.state())
            return np.stack(states, axis=1)

        def cost(states, f):
            m = fits[f][1]
            return cam.project(states[m - 2:m + 1, 0:3]).ravel() - seen[f]

        step, basis = 1e-3, np.vstack([np.zeros(4), np.eye(4)])
        with World(w, cam, [balls[i] for i, _, _, _ in fits for _ in range(per)], fps, 0, apart=True) as sim:
            played = play(sim, [list(g) for _, _, _, g in fits])
            best = []  # per fit: (L1 residual, x, its states)
            for f, (_, _, _, guesses) in enumerate(fits):
                j = min(range(len(guesses)), key=lambda j: np.abs(cost(played[per * f + j], f)).sum())
                best.append((np.abs(cost(played[per * f + j], f)).sum(), guesses[j], played[per * f + j]))
            trial = [b[1] for b in best]
            for it in range(BOUNCE_ITERATIONS):
                played = play(sim, [[trial[f] + step * d for d in basis] for f in range(len(fits))])
                for f in range(len(fits)):
                    r0 = cost(played[per * f], f)
                    if it and np.abs(r0).sum() >= best[f][0]:  # no better: half way back to the best
                        trial[f] = best[f][1] + 0.5 * (trial[f] - best[f][1])
                        continue
                    best[f] = (np.abs(r0).sum(), trial[f], played[per * f])
                    J = np.stack([(cost(played[per * f + 1 + k], f) - r0) / step for k in range(4)], axis=1)
                    trial[f] = trial[f] + np.clip(np.linalg.lstsq(J, -r0, rcond=None)[0], -0.2, 0.2)  # m, m/s
        for f, (i, m, axis, _) in enumerate(fits):
            states = best[f][2]
            if np.sign(states[0, 7 + axis]) == np.sign(states[m, 7 + axis]):
                continue  # the fit found no bounce off that wall
            out_s[i], ok[i] = states[m, 10:13], True
            off = np.abs(cost(states, f)).reshape(3, 2).sum(axis=1)  # per centre
            residual[i], landed[i] = off[1:].sum(), off.max() <= REPLAY_AGREEMENT
            if landed[i]:
                out_v[i], out_z[i] = states[m, 7:10], states[m, 2]
        return out_v, out_s, out_z, ok, landed, residual

    def fit_through(self, centres: np.ndarray, balls, which: np.ndarray, elapsed: float, sliding: float,
                    braking: np.ndarray, iterations=6):
        """For spheres `which` that collided between the first two of the three frames `centres` (3, N, 2), whose
        velocity before it no frame shows: the velocities at the first frame that, played two frames in PyBullet
        (launch spins; the others at their own velocities), land on the other two (Gauss-Newton on forward
        differences, from the velocity after and its reflections off either wall). Returns the world states
        (N, 13) at the last frame, which spheres' fits landed within REPLAY_AGREEMENT there, which within it at
        both frames, and their L1 residuals over both (pixels, inf for the others)."""
        cam, fps = self.camera, self.fps
        radii = np.array([b.radius for b in balls])
        c1, c2, c3 = centres
        start = cam.sphere_centre(c1, radii)
        # the others: the velocity at the first frame of constant acceleration
        base = cam.velocity_to_world(c1, (c2 - c1) - 0.5 * (c3 - 2 * c2 + c1), radii, fps)
        idx = np.flatnonzero(which)
        seen = np.concatenate([c2[idx], c3[idx]], axis=1).ravel()

        with World(self.world, cam, balls, fps, 0) as sim:
            def play(x):
                v = base.copy()
                v[idx, :2] = x.reshape(-1, 2)
                sim.reset(start, v, launch_spin(v, radii, elapsed, sliding, braking))
                sim.step_frame()
                a = cam.project(sim.state()[idx, 0:3])
                sim.step_frame()
                end = sim.state()
                return np.concatenate([a, cam.project(end[idx, 0:3])], axis=1).ravel(), end

            # start from the velocity the later frames say, and its reflections off either wall
            post = cam.velocity_to_world(c2, c3 - c2, radii, fps)[idx, :2]
            guesses = [post * sign for sign in ([1, 1], [-1, 1], [1, -1], [-1, -1])]
            x = min((g.ravel() for g in guesses), key=lambda g: np.abs(play(g)[0] - seen).sum())
            for _ in range(iterations):
                r0 = play(x)[0] - seen
                J = np.stack([(play(x + 1e-3 * e)[0] - seen - r0) / 1e-3 for e in np.eye(len(x))], axis=1)
                step = np.linalg.lstsq(J, -r0, rcond=None)[0]
                x = x + step
                if np.abs(step).max() < 1e-3:
                    break
            fit, end = play(x)
        off = np.abs(fit - seen).reshape(len(idx), 2, 2).sum(axis=2)  # (fits, frames) L1 pixels
        ok, both, residual = np.zeros(len(balls), bool), np.zeros(len(balls), bool), np.full(len(balls), np.inf)
        ok[idx], both[idx] = off[:, 1] <= REPLAY_AGREEMENT, (off <= REPLAY_AGREEMENT).all(axis=1)
        residual[idx] = off.sum(axis=1)
        return end, ok, both, residual

    def decide(self, balls, posterior: np.ndarray, positions, velocities, spins, steps: int):
        """(balls, states): of the rollouts under the CANDIDATES most likely label assignments (each sphere's
        posterior (N, labels) taken as independent), the one whose expected position error (pixels, summed
        over the steps and spheres) under the others, weighted by their probabilities, is least. A sphere's
        label alone decides nothing (of two rollouts the likelier is nearer in expectation); spheres whose
        uncertain labels decide where they meet do. The labels reported stay the most likely ones."""
        joint = [((), 1.0)]  # a beam over the spheres: the best CANDIDATES of products stay the best
        for p in posterior:
            labels = [j for j in np.argsort(-p, kind="stable") if p[j] >= ALTERNATIVE] or [int(p.argmax())]
            joint = sorted(((a + (j,), w * p[j]) for a, w in joint for j in labels), key=lambda aw: -aw[1])[:CANDIDATES]
        if len(joint) < 2:
            return balls, self.rollout(balls, positions, velocities, spins, steps)[0]
        candidates = [[self.relabel(b, j) for b, j in zip(balls, a)] for a, _ in joint]
        rolled = [self.rollout(c, positions, velocities, spins, steps)[0] for c in candidates]
        weights = np.array([w for _, w in joint])
        where = np.stack([self.camera.project(s[1:, :, 0:3]) for s in rolled])  # (candidates, steps, N, 2)
        cost = mean_l1(where[:, None], where[None]).sum(axis=(2, 3)) @ weights  # (candidates,) expected error
        best = int(np.argmin(cost))
        return candidates[best], rolled[best]

    def render(self, pred: "Prediction", steps) -> dict:
        """Replay a prediction's rollout, rendering the given steps (0 is t+q: the reconstruction)."""
        start = pred.states[0]
        _, frames = self.rollout(pred.balls, start[:, 0:3], start[:, 7:10], start[:, 10:13], max(steps), steps)
        return frames

    def predict(self, frames: list[np.ndarray], steps: int, known: tuple[list, dict] | None = None,
                first: int | None = None) -> Prediction:
        """frames: the q buffer frames (RGB uint8), oldest first; first: the clip's index of frames[0], counted
        from the frame the spheres were launched in without spin (None: unknown; `Deanimator.motion`).

        `elapsed` is the wall time of the whole prediction. Our detector reads no flow, so it runs
        while Farnebäck's flows are computed (SpyNet's run after it, on this thread): for ours
        `flow` (start to flows ready) then overlaps `detection`. known (ours): the window's forward flows
        and {buffer index: our detections} already computed (`pipeline.footage.predict_windows`: windows
        that overlap share them).
        """
        start = time.perf_counter()
        seen = self.perceive(frames, known)
        began = time.perf_counter()
        probs = self.probabilities(self.cnn_inputs(frames, seen["forward"], seen["circles"]))  # what the CNN trained on
        return self.conclude(seen, probs, steps, began, start, first)

    def predict_many(self, windows: list[tuple[list[np.ndarray], tuple[list, dict] | None]], steps: int,
                     firsts: list[int | None] | None = None) -> list[Prediction]:
        """predict for each (frames, known) of several windows (and each one's `first`), with one CNN pass over
        all their proposals (a pass over 30 proposals cost 69 ms here, 10 passes over 3 of them 155 ms). Each
        prediction's `cnn` time and `elapsed` count its share of the pass."""
        start = time.perf_counter()
        seen = [self.perceive(frames, known) for frames, known in windows]
        began = time.perf_counter()
        inputs = [self.cnn_inputs(frames, s["forward"], s["circles"]) for (frames, _), s in zip(windows, seen)]
        kept = [x for x in inputs if x is not None]
        probs = self.probabilities(np.concatenate(kept) if kept else None)
        ends = np.cumsum([0 if x is None else len(x) for x in inputs])
        share = (time.perf_counter() - began) / max(len(windows), 1)
        out = []
        for s, a, b, first in zip(seen, np.r_[0, ends[:-1]], ends, firsts or [None] * len(windows)):
            now = time.perf_counter()
            out.append(self.conclude(s, probs[a:b], steps, now - share, now - share - s["elapsed"], first))
        return out

    def perceive(self, frames: list[np.ndarray], known=None) -> dict:
        """The proposals of a window and the flows the CNN reads, timed (predict's first part)."""
        q = len(frames)
        timings = {}
        start = time.perf_counter()
        # Only the flows this estimator reads: the CNN's forward flows (none for the buffer-only input), and
        # the backward flows of the thesis's backtracking or flow velocity (ours follows its detections).
        parts, pairs = self.parts, list(range(q - 1))
        backward = parts["detector"] == "thesis" or parts["velocity"] == "flow"
        if known is None:
            flows = start_flows(frames, self.flow, self.params["flow"], self.spynet,
                                forward=pairs if self.meta["kind"] != "buffer" else [],
                                backward=pairs if backward else [])
        elif not backward:
            flows = lambda boxes=None: (dict(enumerate(known[0])), {})  # noqa: E731
        else:
            raise ValueError("Deanimator.predict: known flows and detections are our detector's alone")

        def propose(backward):
            began = time.perf_counter()
            out = window_proposals(dict(enumerate(frames)), backward, -1, q, parts["detector"], self.replay,
                                   self.camera, None if known is None else known[1], parts["fit"] == "buffer")
            return out, time.perf_counter() - began

        if backward:  # the thesis's backtracking and flow velocity read the backward flows
            forward, backward = flows()
            timings["flow"] = time.perf_counter() - start
            proposals, timings["detection"] = propose(backward)
        else:  # ours reads no flow to detect: it detects while Farnebäck runs on the worker threads
            proposals, timings["detection"] = propose({})
            forward, _ = flows(flow_boxes(proposals[0], *frames[0].shape[:2]) if self.boxes else None)
            timings["flow"] = time.perf_counter() - start
        circles, colours, v_ours, v_flow = proposals
        return {"circles": circles, "colours": colours, "velocity_px": v_ours if parts["velocity"] == "buffer" else v_flow,
                "forward": [forward[i] for i in sorted(forward)], "timings": timings,
                "elapsed": time.perf_counter() - start}

    def conclude(self, seen: dict, probs: np.ndarray, steps: int, began: float, start: float,
                 first: int | None = None) -> Prediction:
        """Labels, intrinsics, the state and its rollout from a window's proposals and the CNN's probabilities
        (predict's last part; `began`: when the CNN started, `start`: when the prediction did)."""
        circles, colours, velocity_px, timings = seen["circles"], seen["colours"], seen["velocity_px"], seen["timings"]
        first = first if self.parts["launch"] == "known" else None
        if self.calibration is not None:
            ratio, shading = self.calibration
            circles = np.concatenate([circles[..., :2], circles[..., 2:] / ratio], axis=-1)
            colours = np.clip(colours / shading, 0.0, 1.0)
        cnn_labels, (labels, posterior, told) = probs.argmax(1), self.label(probs, circles, colours, first)
        timings["cnn"] = time.perf_counter() - began

        began = time.perf_counter()
        if self.parts["fit"] == "buffer":  # the state's circle at t+q; the buffer's centres stay as seen
            last = np.column_stack([fitted_centre(circles[..., :2], circles[-1, :, 2], self.replay), circles[-1, :, 2]])
        else:
            last = circles[-1]
        if self.replay is not None and self.parts["velocity"] == "buffer":  # ours
            velocity_px = self.launch_velocity(circles, velocity_px, first, posterior)
        radii = self.camera.sphere_radius_m(last[:, 2])
        velocities = self.camera.velocity_to_world(last[:, :2], velocity_px, radii, self.fps)
        balls = self.balls(labels, radii, colours)
        velocities, spins, heights = self.motion(circles, balls, velocities, first, posterior)
        positions = self.camera.backproject(last[:, :2], heights)  # on the floor, or where a replay lifted it
        if self.parts["decision"] == "expected":
            balls, states = self.decide(balls, posterior, positions, velocities, spins, steps)
        else:
            states, _ = self.rollout(balls, positions, velocities, spins, steps)
        timings["physics"] = time.perf_counter() - began
        circles = np.concatenate([circles[:-1], last[None]])
        return Prediction(circles, colours, velocity_px, labels, cnn_labels, posterior, balls, states, told,
                          {k: timings[k] for k in ("flow", "detection", "cnn", "physics")},
                          time.perf_counter() - start)
