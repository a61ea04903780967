"""The few-shot segmenter and the registry of methods built from it.

:class:`FewShotSegmenter` is an encoder and a few-shot head. The encoder (:class:`RGBDEncoder`) is
the left half of the paper's Fig. 2: RGB backbone and depth module → fusion. The head
(:mod:`ncl.heads`) summarises the support set and predicts the query; NCL's is the right half:
mask-pooled positive/negative prototypes → cosine maps q+ and q− → light decoder. Every
method of the comparison is the same encoder with a head chosen by :class:`ModelConfig`
and a set of modules trained during adaptation (:data:`METHODS`), so they share backbone,
data path and evaluation:

* ``ncl`` — the paper's method: lidar branch, local (RoIAlign-style) prototypes, both
  branches (p2p + n2p), decoder (:mod:`ncl.heads.prototype`); adaptation trains the depth
  module and the decoder.
* ``vision`` — NCL without the lidar branch (the RGB feature goes straight to the
  prototypes); adaptation trains the decoder.
* ``panet`` — PANet (Wang et al., ICCV 2019) on the same RGB-D encoder: global-average
  prototypes, logits = 20 × cosine, no decoder, prototype alignment (PAR) loss
  (:mod:`ncl.heads.panet`); adaptation trains the depth module (its only module outside the
  frozen backbone + fusion).
* ``cwt`` — CWT (Lu et al., ICCV 2021) on the same RGB-D encoder: a per-episode linear
  classifier fitted on the support, adapted to each query by the classifier weight
  transformer; adaptation trains the transformer (:mod:`ncl.heads.cwt`).
* ``bam`` — BAM (Lang et al., CVPR 2022) on the same RGB-D encoder: meta learner (query
  feature, prototypes, prior masks), base learner (supervised freespace/obstacle head,
  frozen after pretraining) and the Gram-distance ensemble; adaptation trains the meta
  learner and the ensemble (:mod:`ncl.heads.bam`).

The paper's ablations are registered here too (Tables III and IV of the paper and two of our own):

* ``ncl_-h-w``, ``ncl_-h+w``, ``ncl_+h-w`` — the depth module with stage 1 (horizontal: beams →
  image columns) and/or stage 2 (vertical: down each column) attention removed
  (``ModelConfig.horizontal``/``vertical``); ``-h-w`` is the paper's baseline, the scan warped
  to the image columns by the camera FOV and duplicated down the rows, and each single-stage
  variant adds its one stage to that baseline: ``-h+w`` attends down the warped columns,
  ``+h-w`` duplicates the attention-registered columns down the rows
  (:class:`ncl.encoders.DepthAttention`). ``ncl`` itself is ``+h+w``. The letters follow the
  caption of the paper's Table III, "H and W represent horizontal and vertical attention
  blocks respectively" (its text reads them as height and width attention instead, i.e. the
  other way round).
* ``ncl_p2p`` — NCL without the negative (n2p) prototypes: Table IV's "+p2p −n2p".
* ``ncl_gap`` — NCL with one global-average prototype per polarity instead of the local
  (RoIAlign-style) grid.
* ``vision_p2p`` — vision-only without n2p: column 3 of the paper's Fig. 5 (no depth module,
  no NCL).

**Fusion variants.** Every method with a lidar branch exists on every fusion of
:data:`ncl.fusion.FUSIONS` as ``<method>@<fusion>``, e.g. ``ncl@dformer`` or
``ncl_p2p@dformer`` (:func:`get_method` parses the suffix; nothing is registered per
fusion). The suffix only overrides ``ModelConfig.fusion``: the model's ``config.method`` stays
the base name, so the trainable split and the state dict layout are the base method's, and
:func:`variant_name` recovers the canonical name from a config (a method on its own default
fusion has no suffix: ``ncl@cmx`` is ``ncl``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import torch
from torch import nn

from envs.config import ConfigError, check_bounds, from_dict, to_dict
from ncl.encoders import DepthAttention, RGBBackbone
from ncl.fusion import FUSIONS, make_fusion
from ncl.heads import HEADS, FewShotHead, HeadConfig

# The flat layout of the configs stored with the shipped weights (ncl/weights/*.safetensors metadata,
# and the "model" entry of their provenance files): the head's options beside the encoder's, the head
# named after its last stage. Flat head name → (head, {flat option: field of the head's config}).
# Options a head ignored in that layout (the pooling of cwt/bam, which always pooled globally, and of
# the cosine head, which read only the global prototype) have no counterpart and are dropped.
FLAT_HEADS = {
    "decoder": ("prototype", {"pool": "pool", "grid": "grid", "negative": "negative", "decoder_hidden": "hidden"}),
    "cosine": ("panet", {"scale": "scale", "par_weight": "par_weight"}),
    "cwt": ("cwt", {"inner_steps": "inner_steps", "inner_lr": "inner_lr"}),
    "bam": ("bam", {"decoder_hidden": "hidden"}),
}
FLAT_OPTIONS = frozenset(
    {"pool", "grid", "negative", "scale", "par_weight", "decoder_hidden", "inner_steps", "inner_lr"}
)


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of one method: the encoder's fields, the head's name in :data:`ncl.heads.HEADS` and
    that head's own config (``head_config``; None gives the head's defaults).

    ``width``×``height`` is the input image size (multiple of 4)."""

    method: str = "ncl"
    width: int = field(default=160, metadata={"min": 16})
    height: int = field(default=120, metadata={"min": 16})
    num_beams: int = field(default=360, metadata={"min": 8})
    # The scan's beam bearings (envs.specs.LidarConfig): beam i at start + i * step degrees CCW from
    # forward; step 0 is the full-circle convention, beam i at 360 i / num_beams.
    beam_start_deg: float = field(default=0.0, metadata={"min": -360.0, "max": 360.0})
    beam_step_deg: float = field(default=0.0, metadata={"min": -360.0, "max": 360.0})
    max_range: float = field(default=5.0, metadata={"min": 0.1})
    channels: int = field(default=32, metadata={"min": 8})
    depth_dim: int = field(default=32, metadata={"min": 8})
    row_dim: int = field(default=16, metadata={"min": 4})
    heads: int = field(default=4, metadata={"min": 1})  # attention heads of the depth module
    lidar: bool = True
    horizontal: bool = True  # stage-1 attention (−H ablation when False)
    vertical: bool = True  # stage-2 attention (−W ablation when False)
    fusion: str = field(default="cmx", metadata={"choices": tuple(FUSIONS)})
    head: str = "prototype"
    head_config: HeadConfig | None = None

    def __post_init__(self):
        check_bounds(self)
        if self.width % 4 or self.height % 4:
            raise ConfigError(f"image size {self.width}x{self.height} must be a multiple of 4 in both axes")
        if self.fusion not in FUSIONS:
            raise ConfigError(f"unknown fusion {self.fusion!r}; valid: {', '.join(FUSIONS)}")
        if self.head not in HEADS:
            raise ConfigError(f"unknown head {self.head!r}; valid: {', '.join(HEADS)}")
        kind = HEADS[self.head].config_class
        if self.head_config is None:
            object.__setattr__(self, "head_config", kind())
        elif not isinstance(self.head_config, kind):
            raise ConfigError(f"head {self.head!r} takes a {kind.__name__}, got {type(self.head_config).__name__}")

    @property
    def beam_bearings(self) -> tuple[float, float] | None:
        """(start, step) in degrees of a scan other than the full-circle convention, else None."""
        return (self.beam_start_deg, self.beam_step_deg) if (self.beam_start_deg or self.beam_step_deg) else None

    @property
    def feature_size(self) -> tuple[int, int]:
        """(rows, cols) of the feature grid: the image at 1/4."""
        return self.height // 4, self.width // 4

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        """Inverse of :meth:`to_dict`; also reads the flat layout of the shipped weights (:data:`FLAT_HEADS`)."""
        if not isinstance(data, dict):
            return from_dict(cls, data)  # the error names the type
        data = _nest_flat_head(data)
        config = from_dict(cls, {k: v for k, v in data.items() if k != "head_config"})
        if "head_config" not in data:
            return config
        kind = HEADS[config.head].config_class
        return dataclasses.replace(config, head_config=from_dict(kind, data["head_config"], "head_config"))


def _nest_flat_head(data: dict) -> dict:
    """A config dict in the flat layout of :data:`FLAT_HEADS` rewritten with ``head``/``head_config``."""
    if "head_config" in data or not FLAT_OPTIONS & data.keys():
        return data
    flat = data.get("head", "decoder")
    if flat not in FLAT_HEADS:
        flat_options = ", ".join(sorted(FLAT_OPTIONS & data.keys()))
        raise ValueError(
            f"head = {flat!r} in a config with flat head options ({flat_options}); valid there: {', '.join(FLAT_HEADS)}"
        )
    head, names = FLAT_HEADS[flat]
    rest = {k: v for k, v in data.items() if k not in FLAT_OPTIONS and k != "head"}
    return {**rest, "head": head, "head_config": {new: data[old] for old, new in names.items() if old in data}}


def make_config(**options) -> ModelConfig:
    """A :class:`ModelConfig` from flat options: its own fields by name, and the fields of the head's
    config by name too (``grid=2`` for the prototype head), applied over ``head_config`` if given."""
    head = options.get("head", ModelConfig.head)
    if head not in HEADS:
        raise ConfigError(f"unknown head {head!r}; valid: {', '.join(HEADS)}")
    kind = HEADS[head].config_class
    own = {f.name for f in dataclasses.fields(ModelConfig)}
    head_fields = {f.name for f in dataclasses.fields(kind)} - own
    unknown = sorted(set(options) - own - head_fields)
    if unknown:
        raise ConfigError(
            f"unknown model option {unknown[0]!r} for head {head!r}; valid: {', '.join(sorted(own | head_fields))}"
        )
    model = {k: v for k, v in options.items() if k in own}
    head_config = model.pop("head_config", None) or kind()
    if not isinstance(head_config, kind):
        raise ValueError(f"head {head!r} takes a {kind.__name__}, got {type(head_config).__name__}")
    changes = {k: v for k, v in options.items() if k in head_fields}
    return ModelConfig(**model, head_config=dataclasses.replace(head_config, **changes))


@dataclass(frozen=True)
class Method:
    """A registered method: its config overrides (flat options of :func:`make_config`) and the modules
    adaptation trains, as dotted paths into :class:`FewShotSegmenter` (``encoder.depth``, ``head.decoder``)."""

    name: str
    description: str
    overrides: dict
    trainable: tuple[str, ...]

    @property
    def base(self) -> str:
        """The registered name without a ``@fusion`` suffix (what ``ModelConfig.method`` holds)."""
        return self.name.partition("@")[0]

    def config(self, **changes) -> ModelConfig:
        """This method's config, with ``changes`` (flat options of :func:`make_config`) applied."""
        return make_config(**{**self.overrides, **changes, "method": self.base})


METHODS: dict[str, Method] = {}


def register(method: Method) -> Method:
    """Add a method to :data:`METHODS` (the baselines and ablations use this)."""
    if not method.name or any(ch in method.name for ch in "@,/ "):
        raise ValueError(
            f"method name {method.name!r} must be non-empty without '@', ',', '/' or spaces "
            "('@' introduces a fusion variant)"
        )
    METHODS[method.name] = method
    return method


register(
    Method(
        "ncl",
        "NCL: RGB + lidar two-stage attention, local prototypes, p2p + n2p, decoder",
        {},
        ("encoder.depth", "head.decoder"),
    )
)
register(Method("vision", "NCL without the lidar branch (vision only)", {"lidar": False}, ("head.decoder",)))
# The baselines keep the shared RGB-D encoder (lidar + fusion) so the comparison isolates the
# few-shot head.
register(
    Method(
        "panet", "PANet: GAP prototypes, 20×cosine, PAR loss, same RGB-D encoder", {"head": "panet"}, ("encoder.depth",)
    )
)
register(
    Method(
        "cwt",
        "CWT: support-fitted linear classifier + classifier weight transformer, same RGB-D encoder",
        {"head": "cwt"},
        ("head.transformer",),
    )
)
register(
    Method(
        "bam",
        "BAM: meta learner + supervised base learner + Gram-distance ensemble, same RGB-D encoder",
        {"head": "bam"},
        ("head.meta", "head.ensemble"),
    )
)

# -- ablations (paper Tables III and IV, Fig. 5; pooling is ours). Same trainable split as ncl.
register(
    Method(
        "ncl_-h-w",
        "NCL, depth module without both attention stages: the scan warped to the image "
        "columns by the camera FOV, duplicated down the rows (paper Table III baseline)",
        {"horizontal": False, "vertical": False},
        ("encoder.depth", "head.decoder"),
    )
)
register(
    Method(
        "ncl_-h+w",
        "NCL, depth module without the horizontal (beam → column) attention "
        "(a learned linear beam → column map instead)",
        {"horizontal": False},
        ("encoder.depth", "head.decoder"),
    )
)
register(
    Method(
        "ncl_+h-w",
        "NCL, depth module without the vertical (row) attention (per-row MLP instead)",
        {"vertical": False},
        ("encoder.depth", "head.decoder"),
    )
)
register(
    Method(
        "ncl_p2p",
        "NCL without the negative (n2p) prototypes: positive prototype matching only (paper Table IV, +p2p -n2p)",
        {"negative": False},
        ("encoder.depth", "head.decoder"),
    )
)
register(
    Method(
        "ncl_gap",
        "NCL with one global-average prototype per polarity instead of local mask pooling",
        {"pool": "gap"},
        ("encoder.depth", "head.decoder"),
    )
)
register(
    Method(
        "vision_p2p",
        "vision only and without n2p: no depth module, no NCL (paper Fig. 5, column 3)",
        {"lidar": False, "negative": False},
        ("head.decoder",),
    )
)


def get_method(name: str) -> Method:
    """A method by name; unknown names list the valid ones.

    ``<method>@<fusion>`` is ``<method>`` on another fusion module (module docstring); the
    method must have a lidar branch, since without one there is nothing to fuse.
    """
    base, at, fusion = name.partition("@")
    try:
        method = METHODS[base]
    except KeyError:
        raise ConfigError(
            f"unknown method {base!r}; valid: {', '.join(METHODS)} "
            f"(each with lidar also as <method>@<fusion>, fusions: {', '.join(FUSIONS)})"
        ) from None
    if not at:
        return method
    if fusion not in FUSIONS:
        raise ConfigError(f"unknown fusion {fusion!r} in method {name!r}; valid: {', '.join(FUSIONS)}")
    if not method.config().lidar:
        raise ConfigError(
            f"method {base!r} has no lidar branch, so no fusion to choose: use {base!r} without @{fusion}"
        )
    return dataclasses.replace(
        method,
        name=name,
        description=f"{method.description}; {fusion} fusion",
        overrides={**method.overrides, "fusion": fusion},
    )


def canonical_name(name: str) -> str:
    """``name`` with a redundant ``@fusion`` suffix dropped (``ncl@cmx`` → ``ncl``); checks it too."""
    return variant_name(get_method(name).config())


def variant_name(config: ModelConfig) -> str:
    """The method name a config is an instance of: ``config.method``, plus ``@<fusion>`` when the
    fusion differs from that method's own (and the model has a fusion at all)."""
    own = get_method(config.method).config()
    if not config.lidar or config.fusion == own.fusion:
        return config.method
    return f"{config.method}@{config.fusion}"


def with_fusion(name: str, fusion: str | None) -> str:
    """``name`` on ``fusion`` (canonical), or unchanged if the method has no lidar or ``fusion`` is None."""
    method = get_method(name)
    if fusion is None or not method.config().lidar:
        return canonical_name(name)
    return canonical_name(f"{method.base}@{fusion}")


class RGBDEncoder(nn.Module):
    """The shared encoder: RGB backbone, and with lidar the two-stage depth module and the fusion →
    fused features [N, C, H/4, W/4]. Without lidar the RGB feature is the output.

    Shapes: rgb [N, 3, H, W] in [0, 1], scan [N, beams] metres.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = config
        rows, cols = c.feature_size
        self.image_size, self.num_beams, self.channels = (c.height, c.width), c.num_beams, c.channels
        self.rgb = RGBBackbone(c.channels)
        self.depth = (
            DepthAttention(
                c.num_beams,
                rows,
                cols,
                c.channels,
                c.depth_dim,
                c.row_dim,
                c.heads,
                c.max_range,
                c.horizontal,
                c.vertical,
                beam_bearings=c.beam_bearings,
            )
            if c.lidar
            else None
        )
        self.fusion = make_fusion(c.fusion, c.channels) if c.lidar else None

    def check_inputs(self, rgb: torch.Tensor, scan: torch.Tensor | None) -> None:
        """ValueError naming the expected shape if rgb/scan do not fit this encoder (``scan`` None: rgb only)."""
        (height, width), beams = self.image_size, self.num_beams
        if rgb.dim() != 4 or tuple(rgb.shape[1:]) != (3, height, width):
            raise ValueError(
                f"rgb must be [N, 3, {height}, {width}] for this model ({width}x{height}), got {list(rgb.shape)}"
            )
        if scan is not None and (scan.dim() != 2 or scan.shape[1] != beams):
            raise ValueError(f"scan must be [N, {beams}] (one range per beam), got {list(scan.shape)}")
        if scan is not None and scan.shape[0] != rgb.shape[0]:
            raise ValueError(f"rgb batch {rgb.shape[0]} and scan batch {scan.shape[0]} differ")

    def rgb_features(self, rgb: torch.Tensor) -> torch.Tensor:
        return self.rgb(rgb)

    def fuse(self, rgb_feat: torch.Tensor, scan: torch.Tensor, depth_feat: torch.Tensor | None = None) -> torch.Tensor:
        """Fused feature from cached RGB features (the RGB backbone is frozen in adaptation).

        ``depth_feat`` is the depth module's output for ``scan`` where the caller already has it
        (:class:`ncl.adapt.Adapted` keeps the last one: a lidar repeats its scan between
        revolutions); otherwise it is computed."""
        if self.depth is None:
            return rgb_feat
        return self.fusion(rgb_feat, self.depth(scan) if depth_feat is None else depth_feat)

    def forward(self, rgb: torch.Tensor, scan: torch.Tensor) -> torch.Tensor:
        self.check_inputs(rgb, scan)
        return self.fuse(self.rgb_features(rgb), scan)


class FewShotSegmenter(nn.Module):
    """Support (rgb, scan, mask) × K + query (rgb, scan) → query freespace logits: an
    :class:`RGBDEncoder` and a few-shot head (:class:`ncl.heads.FewShotHead`).

    ``config`` is the recipe both were built from (:meth:`from_config`); it is saved with the
    weights and names the method whose trainable split adaptation uses. Shapes: rgb
    [N, 3, H, W] in [0, 1], scan [N, beams] metres, masks [.., H, W] with 1 = freespace.
    Logits are [B, 2, H, W] (channel 1 = freespace).
    """

    def __init__(self, encoder: RGBDEncoder, head: FewShotHead, config: ModelConfig):
        super().__init__()
        if type(head) is not HEADS[config.head] or head.config != config.head_config:
            raise ValueError(
                f"head {type(head).__name__} with {head.config} is not the config's "
                f"{config.head!r} head with {config.head_config}"
            )
        if encoder.channels != head.channels:
            raise ValueError(f"encoder gives {encoder.channels} channels, the head takes {head.channels}")
        self.config = config
        self.encoder = encoder
        self.head = head

    @classmethod
    def from_config(cls, config: ModelConfig) -> FewShotSegmenter:
        """A freshly initialised model of ``config`` (encoder first, then head)."""
        encoder = RGBDEncoder(config)
        head = HEADS[config.head](config.head_config, config.channels, (config.height, config.width))
        return cls(encoder, head, config)

    # -- encoding ---------------------------------------------------------------------
    def check_inputs(self, rgb: torch.Tensor, scan: torch.Tensor | None) -> None:
        self.encoder.check_inputs(rgb, scan)

    def rgb_features(self, rgb: torch.Tensor) -> torch.Tensor:
        return self.encoder.rgb_features(rgb)

    def fuse(self, rgb_feat: torch.Tensor, scan: torch.Tensor) -> torch.Tensor:
        """Fused feature from cached RGB features (the RGB backbone is frozen in adaptation)."""
        return self.encoder.fuse(rgb_feat, scan)

    def features(self, rgb: torch.Tensor, scan: torch.Tensor) -> torch.Tensor:
        return self.encoder(rgb, scan)

    # -- episodes ---------------------------------------------------------------------
    def forward(self, s_rgb, s_scan, s_mask, q_rgb, q_scan) -> torch.Tensor:
        """Episodes: s_* [B, K, ...], q_* [B, ...] → query logits [B, 2, H, W]."""
        b, k = s_rgb.shape[:2]
        s_feat = self.features(s_rgb.flatten(0, 1), s_scan.flatten(0, 1)).unflatten(0, (b, k))
        q_feat = self.features(q_rgb, q_scan)
        return self.head.logits(q_feat, self.head.summarise(s_feat, s_mask).expand(q_feat.shape[0]))

    def episode_loss(self, s_feat, s_mask, q_feat, q_mask) -> tuple[torch.Tensor, torch.Tensor]:
        """The head's episode loss (cross-entropy on the query, + PANet's PAR term, + BAM's meta and base
        terms) and the query logits. s_feat [B or 1, K, C, h, w], s_mask [B or 1, K, H, W], q_feat
        [B, C, h, w], q_mask [B, H, W]; a support batch of 1 is shared by all B queries."""
        return self.head.loss(s_feat, s_mask, q_feat, q_mask)

    def adaptation_loss(self, feat: torch.Tensor, mask: torch.Tensor) -> torch.Tensor | None:
        """The loss few-shot adaptation minimises on the K support frames (feat [K, C, h, w], mask
        [K, H, W]), or None where this method does not train at test time (BAM at 1-shot)."""
        return self.head.adaptation_loss(feat, mask)

    # -- parameter split --------------------------------------------------------------
    def trainable_modules(self) -> list[nn.Module]:
        """The modules few-shot adaptation trains (the method's registered split; absent ones skipped,
        e.g. the depth module of a model built without lidar)."""
        mods = [self._module(path) for path in get_method(self.config.method).trainable]
        return [m for m in mods if m is not None]

    def _module(self, path: str) -> nn.Module | None:
        mod = self
        for name in path.split("."):
            if not hasattr(mod, name):
                raise ValueError(
                    f"method {self.config.method!r} trains {path!r}, but this model has no {name!r} "
                    f"in {type(mod).__name__}"
                )
            mod = getattr(mod, name)
            if mod is None:  # an optional module this config leaves out
                return None
        if not isinstance(mod, nn.Module):
            raise ValueError(f"method {self.config.method!r} trains {path!r}, which is not a module")
        return mod

    def parameter_counts(self) -> tuple[int, int]:
        """(trainable during adaptation, total), as the paper's Table I."""
        trainable = sum(p.numel() for m in self.trainable_modules() for p in m.parameters())
        return trainable, sum(p.numel() for p in self.parameters())


def build_model(method: str, **changes) -> FewShotSegmenter:
    """A freshly initialised model of a registered method (options of :func:`make_config` may be overridden)."""
    return FewShotSegmenter.from_config(get_method(method).config(**changes))
