"""RunConfig: one experiment (flags, options, seed, preset, device, output folder), validated.

Validation happens before any data is generated or any file is written, and refuses unknown
keys, wrong types (the string "true" is not a boolean), impossible values and device="cuda"
without a GPU, with one message naming the field.
"""
from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field

from ..evaluation.navhard import FUTURE as NAVHARD_FUTURE
from ..models.diffusion import ANCHORS as DIFFUSION_ANCHORS
from ..models.evidence import RASTER_BEV_X, RASTER_BEV_Y, RASTER_RESOLUTION, SCALE_EVIDENCE
from ..models.fusion import FUSION_INPUTS, FUSION_MODES, FUSION_RESIDUALS
from ..models.gate import GATE_TARGETS
from ..models.laplace import SCALE_ACTIVATIONS
from ..models.losses import MODE_SCORES
from ..models.model import PLANNER_READS, ModelConfig
from ..models.planner import PERCEPTION_SOURCES
from ..world.config import ConfigError, WorldConfig
from ..world.observe import N_FUT

PLANNERS = ("sparsedrive", "diffusiondrive", "constant_velocity", "ego_mlp")
LEARNED_PLANNERS = PLANNERS[:2]  # planners that read perception (the model's, or an instrument row's)
DIFFUSION_STATUS = ("current", "history")
DYNAMIC_VERTICES = ("corners_centre", "centre")
UNCERTAINTY_SOURCES = ("predicted", "oracle", "constant")
DEVICES = ("cpu", "cuda")
BENCHMARKS = ("open_loop", "navhard")
CHECKPOINTS = ("best", "last")

# Data and schedule of each preset. The test scenes are the same for every row and seed of a
# preset (data_seed), so rows can be compared paired, scene by scene. The paper preset scores
# 3 000: a plan collides in about 0.3 % of scenes, so with 1 000 the interval on col avg is mostly
# counting noise.
PRESETS = {
    "smoke": dict(train_scenes=48, planner_scenes=48, val_scenes=16, test_scenes=24, epochs=2, planner_epochs=1,
                  batch_size=16, lr=2e-3),
    "quick": dict(train_scenes=1000, planner_scenes=2000, val_scenes=200, test_scenes=500, epochs=8, planner_epochs=4,
                  batch_size=32, lr=2e-3),
    "paper": dict(train_scenes=3000, planner_scenes=10000, val_scenes=300, test_scenes=3000, epochs=10, planner_epochs=16,
                  batch_size=32, lr=2e-3),
}
# The two-stage benchmark's presets: its frames have 4 s futures (so the perception stage learns
# from other scenes than the open-loop ones), test_scenes counts groups (20 scored scenes each:
# two stage-1 frames and their stage-2 candidates), and a run must fit in about 6 minutes.
NAVHARD_PRESETS = {
    "smoke": dict(PRESETS["smoke"], test_scenes=2),
    "quick": dict(PRESETS["quick"], test_scenes=40),
    "paper": dict(train_scenes=2000, planner_scenes=4000, val_scenes=200, test_scenes=100, epochs=6, planner_epochs=8,
                  batch_size=32, lr=2e-3),
}
B_TARGETS = ("truth", "sensor")  # RunConfig.b_target
CHOICES = {"gate_target": GATE_TARGETS, "scale_activation": SCALE_ACTIVATIONS, "scale_evidence": SCALE_EVIDENCE, "dynamic_vertices": DYNAMIC_VERTICES,
           "fusion_input": FUSION_INPUTS, "fusion_mode": FUSION_MODES, "fusion_residual": FUSION_RESIDUALS, "uncertainty_source": UNCERTAINTY_SOURCES, "planner": PLANNERS,
           "perception": PERCEPTION_SOURCES, "planner_reads": PLANNER_READS, "diffusion_status": DIFFUSION_STATUS, "preset": tuple(PRESETS), "device": DEVICES,
           "benchmark": BENCHMARKS, "checkpoint": CHECKPOINTS, "mode_score": MODE_SCORES, "b_target": B_TARGETS}

MAX_SHIFT_PIXELS = 8  # shift_augment: more would move a scene's elements off a 64-pixel raster wholesale


@dataclass(frozen=True)
class RunConfig:
    # --- the paper's three modules (all off: the baseline) ---------------------------------------
    s_uncer: bool = False            # static (map) Laplace head + uncertainty fusion of map queries
    d_uncer: bool = False            # dynamic (agent) Laplace head + uncertainty fusion of agent queries
    uncer_gate: bool = False         # uncertainty-aware gate on history
    gate_target: str = "temporal"    # "temporal": one weight per step of the temporal features; "ego": L x T on ego status
    # --- where the official code differs from the paper (the paper's choice is the default) -----
    scale_activation: str = "softplus"        # "softplus" + 1e-6 (paper) or "clamp" (code: clamp(softplus, 1e-3, 5 / 10))
    dynamic_vertices: str = "corners_centre"  # "corners_centre": 4 corners + centre (paper); "centre" only (code)
    scale_evidence: str = "query"             # b from the decoder query (paper), or "patch": plus the raster
                                              # around each predicted vertex (ours: models.evidence)
    map_refine: bool = False                  # each predicted map vertex moved by what the raster around it
                                              # shows (ours: models.evidence)
    b_target: str = "truth"                   # what the Laplace heads' b is fitted to: "truth", the head's error against
                                              # the ground truth (the paper's NLL); "sensor", the sensor's own error at
                                              # each vertex, mu then fitted by L1 (ours: a b that describes the sensor's
                                              # noise, what the instrument rows give the planner as true b)
    shift_augment: int = 0                    # learned perception: each first-stage training scene translated by up
                                              # to this many whole pixels in x and y, raster and labels together, so
                                              # the map's place is read from the raster, not from the layout
                                              # (ours: experiment.augment; 0: none, the paper's)
    fusion_input: str = "vertices"            # "vertices": mu and b (paper); "scale": b only (code)
    fusion_mode: str = "attention"            # "attention": queries attend to the branch's features (paper);
                                              # "concat": each query + its own element's feature -> MLP (code);
                                              # "film": each query scaled and shifted by an MLP of its own feature (ours)
    fusion_residual: str = "norm"             # "norm": LayerNorm(Q + fused), as mmcv's blocks; "zero_init": Q + fused,
                                              # the fused part zero-initialised, so the module starts as the identity
    fusion_delay: int = 0                     # planner epochs the way in for b (fusion module, token_scale) waits,
                                              # frozen at the identity (a fusion needs fusion_residual "zero_init");
                                              # frozen in the first stage too
    b_lr_scale: float = 1.0                   # learning rate of the way in for b (fusion modules, token_scale) as a
                                              # multiple of lr (ours: a probe of whether the module's noisy steps cost
                                              # the planner its fit; 1: the same as the rest)
    gate_bias: float = 0.0                    # initial bias of the gate projection (code: 1.0, gate starts ~0.73)
    token_scale: bool = False                 # a probe of the instrument rows: each token's MLP reads its vertices'
                                              # true log b beside their positions (b with no fusion module),
                                              # through weights that start at zero
    plan_clearance: float = 0.0               # weight of a training-only term keeping the trained plan 0.5 m clear of
                                              # where the agents truly go (ours, after VAD's ego-agent constraint;
                                              # 0: imitation only, as the paper)
    mode_score: str = "anchor"                # the mode the planner learns to score highest: "anchor": that of the anchor
                                              # nearest the expert (the trained mode); "plan": the one whose plan is nearest
                                              # (SparseDrive's target); "safe_plan": nearest once room it lacks to the
                                              # agents' true futures counts (ours; models.losses)
    fresh_noise: bool = False                 # instrument "sensor" rows: every training batch draws the sensor's noise
                                              # afresh from the true b (the world's Laplace draw, anew), so a planner
                                              # cannot learn a training scene's draw by heart; tests read the stored draw
    b_jitter: float = 0.0                     # instrument rows with b: every training batch reads each vertex's b times
                                              # exp(N(0, b_jitter)), a probe of whether an exact b lets a planner learn
                                              # its training scenes by it (ours; 0: none); tests read the true b
    uncertainty_source: str = "predicted"     # "oracle": fusion gets the world's true noise scale of matched elements;
                                              # "constant" (instrument rows): every vertex the same b, a control
    planner: str = "sparsedrive"     # "sparsedrive" (the model), "diffusiondrive" (its perception, the mini DiffusionDrive
                                     # planner), or the reference planners "constant_velocity", "ego_mlp"
    diffusion_status: str = "current"  # diffusiondrive: the ego status it reads, the "current" frame (DiffusionDrive)
                                       # or the 4-frame "history" (what the ego-status gate weighs)
    perception: str = "learned"      # what the planner reads: "learned" (BEV decoders), or an instrument row's
                                     # "ground_truth" / "sensor" (rendered vertices; s_uncer, d_uncer: + true b)
    planner_reads: str = "all"       # learned perception: "all" (decoded elements, decoder queries, temporal features)
                                     # "decoded" (the decoded elements only: what an instrument row reads), or
                                     # "decoded_temporal" (those and the temporal features, no decoder queries)
    modes: int = 6                   # planning modes per command (SparseDrive: 6; 1 is a plain regression)
    planner_ensemble: int = 1        # planners from their own initialisations, trained together; >1: the plan
                                     # is the mean of theirs (less spread between seeds, K times the planner's cost)
    # --- the experiment --------------------------------------------------------------------------
    benchmark: str = "open_loop"     # "open_loop": 3 s plans scored by L2 and collisions (Tab. 1, 4), or "navhard":
                                     # 4 s plans scored by the two-stage EPDMS (Tab. 2, 3; NAVHARD_PRESETS)
    preset: str = "quick"            # data size and schedule: "smoke" (tests), "quick" (minutes), "paper" (reference)
    seed: int = 0                    # model initialisation and batch order
    data_seed: int = 0               # world scenes: train (stream data_seed), val (+1), test (+2)
    device: str = "cpu"              # "cpu", or "cuda" where a GPU exists
    checkpoint: str = "best"         # the weights a run is scored with: "best" (lowest validation L2 over both
                                     # stages) or "last" (the end of the one-cycle schedule: no selection on
                                     # val_scenes' few hundred scenes, so no spread between seeds from it)
    threads: int = 0                 # torch CPU threads; 0: OMP_NUM_THREADS if set, else one per core (a sweep worker uses 1)
    out: str = ""                    # run folder for config.json, metrics.json, log.csv, checkpoints ("" = none)
    world: dict = field(default_factory=dict)  # WorldConfig fields to override (the learned perception: not the BEV; see validate)
    # --- overrides of the preset (None: the preset's value) --------------------------------------
    train_scenes: int | None = None  # training scenes of the first stage (the whole model)
    planner_scenes: int | None = None  # training scenes of the planner stage (they include the first train_scenes)
    val_scenes: int | None = None    # validation scenes (logged every epoch; they pick checkpoint "best")
    test_scenes: int | None = None   # held-out test scenes
    epochs: int | None = None        # passes over the training scenes, the whole model on all its losses
    planner_epochs: int | None = None  # then passes of the planner alone on the frozen perception (0: none)
    hard_train_share: float = 0.0    # share of the first stage's train_scenes that are stage2 scenes (the hard sensor),
                                     # from a stream of their own: the hard test split stays held out (ours; 0: stage1 only)
    hard_train_extra: int = 0        # stage2 scenes of that stream added to the first stage on top of its train_scenes
                                     # (ours; after hard_train_share's, if both: one stream, its first scenes)
    batch_size: int | None = None    # samples per step
    lr: float | None = None          # peak AdamW learning rate (one-cycle schedule)

    def __post_init__(self):
        validate(self)

    def resolved(self, name: str):
        """The value of a preset field: the override, else the preset's (of the run's benchmark)."""
        value = getattr(self, name)
        presets = NAVHARD_PRESETS if self.benchmark == "navhard" else PRESETS
        return presets[self.preset][name] if value is None else value

    @property
    def schedule(self) -> dict:
        return {name: self.resolved(name) for name in PRESETS[self.preset]}

    @property
    def horizon(self) -> int:
        """Waypoints of a plan at 2 Hz: 6 (3 s) open loop, 8 (4 s) on the two-stage benchmark."""
        return NAVHARD_FUTURE if self.benchmark == "navhard" else N_FUT

    @property
    def anchors(self) -> int:
        """Planning anchors of a learned planner, k-means of the training scenes' expert plans:
        DiffusionDrive's trajectory anchors, else one per mode."""
        return DIFFUSION_ANCHORS if self.planner == "diffusiondrive" else self.modes

    def model_config(self) -> ModelConfig:
        names = {f.name for f in dataclasses.fields(ModelConfig)}
        world = self.world_config()
        return ModelConfig(**{k: v for k, v in self.to_dict().items() if k in names},
                           velocity_noise=world.velocity_noise, resolution=world.resolution)

    def world_config(self) -> WorldConfig:
        return WorldConfig.from_dict(self.world)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "RunConfig":
        if not isinstance(values, dict):
            raise ConfigError(f"RunConfig: expected a dict of fields, got {type(values).__name__}")
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ConfigError(f"RunConfig: unknown field {unknown[0]!r} (known: {', '.join(known)})")
        return cls(**values)


def _type_ok(value, hint) -> bool:
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if hint is dict:
        return isinstance(value, dict)
    args = typing.get_args(hint)
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return any(value is None if a is type(None) else _type_ok(value, a) for a in args)
    raise TypeError(f"no type check for {hint}")


def _fail(name: str, message: str):
    raise ConfigError(f"RunConfig.{name}: {message}")


def validate(cfg: RunConfig) -> None:
    hints = typing.get_type_hints(RunConfig)
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if not _type_ok(value, hints[f.name]):
            _fail(f.name, f"expected {getattr(hints[f.name], '__name__', hints[f.name])}, got {value!r} "
                          f"({type(value).__name__})")
    for name, allowed in CHOICES.items():
        if getattr(cfg, name) not in allowed:
            _fail(name, f"must be one of {allowed}, got {getattr(cfg, name)!r}")
    for name in ("seed", "data_seed", "threads"):
        if getattr(cfg, name) < 0:
            _fail(name, f"must be >= 0, got {getattr(cfg, name)}")
    if cfg.planner_epochs is not None and cfg.planner_epochs < 0:
        _fail("planner_epochs", f"must be >= 0, got {cfg.planner_epochs}")
    for name in ("modes", "planner_ensemble", "train_scenes", "planner_scenes", "val_scenes", "test_scenes", "epochs", "batch_size"):
        if getattr(cfg, name) is not None and getattr(cfg, name) < 1:  # modes, planner_ensemble: never None
            _fail(name, f"must be >= 1, got {getattr(cfg, name)}")
    if cfg.planner in LEARNED_PLANNERS and cfg.resolved("train_scenes") < cfg.anchors:
        _fail("train_scenes", f"the planner's {cfg.anchors} anchors are k-means of the training scenes' expert "
                              f"plans: needs at least {cfg.anchors}, got {cfg.resolved('train_scenes')}")
    if not 0 <= cfg.hard_train_share < 1:
        _fail("hard_train_share", f"is a share of the training scenes, in [0, 1), got {cfg.hard_train_share!r}")
    if cfg.hard_train_extra < 0:
        _fail("hard_train_extra", f"is a number of stage2 scenes, >= 0, got {cfg.hard_train_extra!r}")
    for name in ("hard_train_share", "hard_train_extra"):
        if getattr(cfg, name) and cfg.benchmark == "navhard":
            _fail(name, "mixes stage2 scenes into the open-loop training; the two-stage benchmark has its own frames")
    if cfg.lr is not None and not 0 < cfg.lr < 1:
        _fail("lr", f"must be in (0, 1), got {cfg.lr}")
    if not -10 <= cfg.gate_bias <= 10:
        _fail("gate_bias", f"must be in [-10, 10] (a sigmoid bias), got {cfg.gate_bias}")
    if cfg.scale_evidence == "patch" and not (cfg.s_uncer or cfg.d_uncer):
        _fail("scale_evidence", "'patch' adds to the Laplace heads' b, which needs s_uncer or d_uncer")
    if (cfg.map_refine or cfg.scale_evidence != "query") and cfg.perception != "learned":
        _fail("map_refine" if cfg.map_refine else "scale_evidence", "refines the learned perception; an instrument row has none")
    if cfg.b_target != "truth" and (cfg.perception != "learned" or not (cfg.s_uncer or cfg.d_uncer)):
        _fail("b_target", "chooses what the learned Laplace heads' b is fitted to; this row has none")
    if not 0 <= cfg.shift_augment <= MAX_SHIFT_PIXELS:
        _fail("shift_augment", f"is a number of whole pixels in [0, {MAX_SHIFT_PIXELS}], got {cfg.shift_augment!r}")
    if cfg.shift_augment and (cfg.perception != "learned" or cfg.planner not in LEARNED_PLANNERS):
        _fail("shift_augment", "shifts the scenes the learned perception trains on; this row has none")
    if cfg.uncertainty_source != "predicted" and not (cfg.s_uncer or cfg.d_uncer):
        _fail("uncertainty_source", f"{cfg.uncertainty_source!r} feeds the fusion module, which needs s_uncer or d_uncer")
    if cfg.uncertainty_source == "constant" and cfg.perception == "learned":
        _fail("uncertainty_source", "'constant' is a control of the instrument rows; it needs perception 'sensor'")
    if cfg.planner != "sparsedrive" and cfg.planner_ensemble != 1:
        _fail("planner_ensemble", f"planner {cfg.planner!r} is a single planner; leave it at 1")
    if cfg.planner not in LEARNED_PLANNERS and (cfg.s_uncer or cfg.d_uncer or cfg.uncer_gate):
        _fail("planner", f"the reference planner {cfg.planner!r} has no uncertainty modules; unset the flags")
    if cfg.planner == "diffusiondrive":
        if cfg.s_uncer:
            _fail("s_uncer", "UniUncer on DiffusionDrive has D-Uncer and the ego-status gate only (paper Sec. 4)")
        if cfg.uncer_gate and (cfg.gate_target != "ego" or cfg.diffusion_status != "history"):
            _fail("gate_target", "the gate of diffusiondrive weighs the ego-status history: set gate_target='ego' "
                                 "and diffusion_status='history'")
    elif cfg.diffusion_status != "current":
        _fail("diffusion_status", f"chooses what the diffusiondrive planner reads; planner is {cfg.planner!r}")
    if cfg.perception != "learned":
        if cfg.planner not in LEARNED_PLANNERS:
            _fail("perception", f"{cfg.perception!r} feeds a perception-based planner; planner must be one of "
                                f"{LEARNED_PLANNERS}")
        if cfg.perception == "ground_truth" and (cfg.s_uncer or cfg.d_uncer):
            _fail("perception", "'ground_truth' has no noise to fuse; s_uncer and d_uncer need 'sensor' (true b)")
        if cfg.uncertainty_source == "oracle":
            _fail("uncertainty_source", f"an instrument row ({cfg.perception!r}) fuses the world's true b already")
        if cfg.uncer_gate and cfg.gate_target == "temporal":
            _fail("gate_target", "an instrument row has no temporal features; use gate_target='ego'")
    if not 0 <= cfg.plan_clearance <= 100:
        _fail("plan_clearance", f"must be in [0, 100] (a loss weight), got {cfg.plan_clearance}")
    if cfg.plan_clearance and cfg.planner not in LEARNED_PLANNERS:
        _fail("plan_clearance", f"weighs a term of the learned planners' loss; planner {cfg.planner!r} has none")
    if cfg.mode_score != "anchor" and cfg.planner not in LEARNED_PLANNERS:
        _fail("mode_score", f"chooses the target of the learned planners' mode scores; planner {cfg.planner!r} has none")
    if cfg.fresh_noise:
        if cfg.perception != "sensor":
            _fail("fresh_noise", f"redraws the noise of an instrument row's sensor: it needs perception 'sensor', got {cfg.perception!r}")
        correlation = cfg.world_config().noise_correlation
        if correlation:
            _fail("fresh_noise", "draws independent noise per vertex, as the world does only with noise_correlation 0; "
                                 f"this world has {correlation}")
    if not 0 <= cfg.b_jitter <= 3:
        _fail("b_jitter", f"must be in [0, 3] (the s.d. of log b's jitter), got {cfg.b_jitter}")
    if cfg.b_jitter and not (cfg.perception == "sensor" and (cfg.s_uncer or cfg.d_uncer or cfg.token_scale)):
        _fail("b_jitter", "jitters the true b an instrument row reads: it needs perception 'sensor' with s_uncer, d_uncer "
                          "or token_scale")
    if not 0 < cfg.b_lr_scale <= 10:
        _fail("b_lr_scale", f"must be in (0, 10] (a multiple of lr), got {cfg.b_lr_scale}")
    if cfg.b_lr_scale != 1 and not (cfg.s_uncer or cfg.d_uncer or cfg.token_scale):
        _fail("b_lr_scale", "sets the learning rate of the way in for b: it needs s_uncer, d_uncer or token_scale")
    if cfg.fusion_delay < 0:
        _fail("fusion_delay", f"must be >= 0, got {cfg.fusion_delay}")
    if cfg.fusion_delay:
        if not (cfg.token_scale or ((cfg.s_uncer or cfg.d_uncer) and cfg.fusion_residual == "zero_init")):
            _fail("fusion_delay", "holds the way in for b at the identity: it needs token_scale, or s_uncer or d_uncer "
                                  "with fusion_residual 'zero_init'")
        if cfg.fusion_delay >= cfg.resolved("planner_epochs"):
            _fail("fusion_delay", f"must be under planner_epochs ({cfg.resolved('planner_epochs')}), got {cfg.fusion_delay}")
    if cfg.token_scale and (cfg.perception != "sensor" or cfg.planner != "sparsedrive"):
        _fail("token_scale", "reads the world's true b into the tokens of an instrument row: it needs perception "
                             "'sensor' and planner 'sparsedrive'")
    if cfg.planner_reads != "all":
        if cfg.planner != "sparsedrive" or cfg.perception != "learned":
            _fail("planner_reads", "chooses what the learned model's planner reads; it needs planner 'sparsedrive' "
                                   "and perception 'learned'")
        if cfg.planner_reads == "decoded" and cfg.uncer_gate and cfg.gate_target == "temporal":
            _fail("gate_target", "a planner that reads the decoded elements only has no temporal features; "
                                 "use gate_target='ego' or planner_reads='decoded_temporal'")
    if cfg.device == "cuda":
        import torch
        if not torch.cuda.is_available():
            _fail("device", "'cuda' requested but torch sees no GPU on this machine; use 'cpu'")
    try:
        world = cfg.world_config()
    except ConfigError as err:
        _fail("world", str(err))
    bev, side = (tuple(world.bev_x), tuple(world.bev_y)), world.grid_shape[0]
    if cfg.perception == "learned" and cfg.planner in LEARNED_PLANNERS and (bev != (RASTER_BEV_X, RASTER_BEV_Y) or side % 4):
        _fail("world", f"the learned perception reads the raster of bev_x {RASTER_BEV_X} m, bev_y {RASTER_BEV_Y} m "
                       "(its positions are in that frame) with a side of a multiple of 4 pixels (its proposal grid is "
                       f"two stride-2 layers below it: {RASTER_RESOLUTION} m per pixel gives 64, 0.5 m 96); this world has "
                       f"bev_x {bev[0]}, bev_y {bev[1]}, {side} pixels a side at {world.resolution} m. Instrument rows "
                       "(perception 'sensor' or 'ground_truth') and the reference planners take any BEV")
