"""Configuration of MC-Fusion: one dataclass, two named presets (``paper`` and the CPU ``default``).

Values the paper states are marked (paper); the rest are choices stated here with their reason.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass

from vobench.cameras import NUSCENES_CAMERAS  # the fusion input order
from vobench.errors import ConfigError
from vobench.learning.config import TrainConfig

__all__ = ["NUSCENES_CAMERAS", "McFusionConfig"]


@dataclass(frozen=True)
class McFusionConfig(TrainConfig):
    """MC-Fusion hyper-parameters. ``McFusionConfig()`` is the CPU ``default`` preset.

    The trainer fields come from :class:`vobench.learning.config.TrainConfig` (``epochs`` is stage
    1, ``epochs_fusion`` stage 2; ``window`` is the *training clip* in frames, ``window - 1`` pairs;
    ``lr``, ``lr_patience``, ``lr_factor`` are Adam + ReduceLROnPlateau, paper 1e-3, 8, 0.7; the
    ``default`` keeps the rate constant). Checkpoints: stage 1 keeps the epoch with the lowest mean
    over cameras of their own-clock validation RPE, stage 2 the epoch with the lowest validation
    RPE of the fused pose.

    Attributes:
        cameras: channels fused, in input order (a sequence lacking one gets it as always missing).
        reference_camera: the camera whose frame intervals are the fused pose's time steps; every
            camera's arm runs on its own clock and its mixtures are re-expressed over those
            intervals (:mod:`vobench.clocks`).
        max_pair_dt: longest gap (s) between a camera's consecutive frames that still forms a
            pair (:func:`vobench.clocks.own_pairs`): nuScenes frames are 50-100 ms apart, a
            dropped sweep makes 150-200 ms.
        image_size: network input ``(H, W)``.
        encoder_width: channel multiplier of the 9-layer encoder (1.0 = DeepVO's 64..1024).
        encoder_dropout: dropout after each conv layer except the last (DeepVO: 0.2).
        encoder_last_dropout: dropout after the last conv layer (DeepVO: 0.5). The default's
            lighter dropout (0 and 0.2) and Adam 3e-4 (paper: 1e-3) are for fine-tuning the
            flow-pretrained encoder (why: ``benchmarks/history.md``).
        pretrained_encoder: encoder weights to start from: FlowNet's (paper), those of
            ``vobench pretrain`` (DIS-flow pretraining; the default benchmark's), or None.
        share_encoder: one encoder for all cameras (each camera keeps its own BiLSTM and MDN).
            The paper trains its arms independently (``paper``: False). ``default``: True, because
            on a CPU budget every camera's frames then train the same convolutional features
            (6x the data per conv weight, 1/6 of the conv parameters); the BiLSTM + MDN per camera
            still learn each view's own motion pattern and uncertainty. The losses stay
            per-camera and independent.
        lstm_window: frames of the sliding window the bidirectional LSTM sees (paper: 5).
        lstm_hidden, lstm_layers: BiLSTM size (not stated in the paper).
        num_components: Gaussians per camera (paper: M = 5).
        covariance: ``diagonal`` (default) or ``isotropic`` (the paper's formula, one sigma per
            component).
        sigma_min: floor of each sigma in standardised units.
        vo_estimate: what a camera's VO estimate is: ``mixture_mean`` (the moment-matched mean;
            the paper's "mean of the estimated Gaussians") or ``mode_component`` (the mean of the
            most probable component).
        fusion_hidden, fusion_layers, fusion_dropout: the input MLP of the fusion module.
        fusion_rnn_hidden: the fusion LSTM (unidirectional, causal).
        fusion_sigma_input: feed sigma as ``sigma`` (paper) or ``log_sigma``.
        lambda_rot: weight of the Euler-angle error in the fusion MSE (paper: 100).
        camera_dropout: probability that a camera is dropped at a time step during fusion training,
            so the module learns to work with missing cameras.
        epochs_fusion: training epochs of stage 2 (fusion; stage 1 uses ``epochs``).
        finetune_arms: must stay False: stage 2 trains the fusion module on frozen arms (as the
            paper's two-stage description implies), and the reference alignment of the arms'
            mixtures is computed without gradient.
        stage: what the shared trainer optimises: ``arms`` (stage 1, sum of the cameras' NLLs) or
            ``fusion`` (stage 2, the weighted MSE of the fused pose).
        arms_checkpoint: stage 2 starts from the arms (and target scaler) of this stage-1
            checkpoint.
        target_mean, target_std: per-dimension label standardisation; None: measured on the
            training labels by :func:`vobench.mcfusion.method.prepare_config` (then stored).
        inference_chunk: time steps whose images are encoded at once at inference (memory bound).
        fusion_inference: ``window``: each step's fused pose comes from the fusion LSTM run from a
            zero state over the ``window - 1`` steps ending there, as in training (clips of
            ``window - 1`` steps); ``sequence``: one LSTM state carried over the whole sequence.
    """

    name: str = "default"
    window: int = 9
    stride: int = 4
    lr: float = 3e-4
    lr_factor: float = 1.0  # constant rate: patience 8 cannot act in 6 + 6 epochs; the paper preset sets 0.7
    epochs: int = 6
    grad_clip: float = 5.0
    cameras: tuple = NUSCENES_CAMERAS
    reference_camera: str = "CAM_FRONT"
    max_pair_dt: float = 0.3
    encoder_width: float = 0.25
    encoder_dropout: float = 0.0
    encoder_last_dropout: float = 0.2
    pretrained_encoder: str | None = None
    share_encoder: bool = True
    lstm_window: int = 5
    lstm_hidden: int = 128
    lstm_layers: int = 1
    num_components: int = 5
    covariance: str = "diagonal"
    sigma_min: float = 1e-3
    vo_estimate: str = "mixture_mean"
    fusion_hidden: int = 128
    fusion_layers: int = 1
    fusion_dropout: float = 0.2
    fusion_rnn_hidden: int = 128
    fusion_sigma_input: str = "sigma"
    lambda_rot: float = 100.0
    camera_dropout: float = 0.1
    epochs_fusion: int = 6
    finetune_arms: bool = False
    stage: str = "arms"
    arms_checkpoint: str | None = None
    target_mean: tuple | None = None
    target_std: tuple | None = None
    inference_chunk: int = 32
    fusion_inference: str = "window"

    ARCHITECTURE_FIELDS: typing.ClassVar[tuple] = (
        "image_size", "cameras", "encoder_width", "share_encoder", "lstm_hidden", "lstm_layers", "num_components",
        "covariance", "fusion_hidden", "fusion_layers", "fusion_rnn_hidden", "fusion_sigma_input")

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))
        checks = [
            (len(self.cameras) >= 1 and len(set(self.cameras)) == len(self.cameras),
             "cameras must be distinct and non-empty"),
            (self.reference_camera in self.cameras, f"reference_camera {self.reference_camera!r} is not in cameras"),
            (len(self.image_size) == 2 and min(self.image_size) >= 16, "image_size must be (H, W) >= 16"),
            (self.lstm_window >= 1, "lstm_window must be >= 1"),
            (self.num_components >= 1, "num_components must be >= 1"),
            (self.covariance in ("diagonal", "isotropic"), "covariance must be 'diagonal' or 'isotropic'"),
            (self.sigma_min > 0, "sigma_min must be > 0"),
            (self.vo_estimate in ("mixture_mean", "mode_component"),
             "vo_estimate must be 'mixture_mean' or 'mode_component'"),
            (self.fusion_sigma_input in ("sigma", "log_sigma"), "fusion_sigma_input must be 'sigma' or 'log_sigma'"),
            (0.0 <= self.camera_dropout < 1.0, "camera_dropout must be in [0, 1)"),
            (self.max_pair_dt > 0, "max_pair_dt must be > 0"),
            (not self.finetune_arms, "finetune_arms is not supported: the arms' mixtures are aligned to the "
                                     "reference clock without gradient; stage 2 trains the fusion on frozen arms"),
            (self.frame_skips == (1,) and not self.reverse_windows,
             "frame_skips and reverse_windows are not offered for MC-Fusion (its windows span several "
             "camera clocks forwards in time)"),
            (self.lambda_rot >= 0, "lambda_rot must be >= 0"),
            (self.stage in ("arms", "fusion"), "stage must be 'arms' or 'fusion'"),
            (self.inference_chunk >= 1, "inference_chunk must be >= 1"),
            (self.fusion_inference in ("window", "sequence"), "fusion_inference must be 'window' or 'sequence'"),
            (self.target_std is None or (len(self.target_std) == 6 and min(self.target_std) > 0),
             "target_std must be 6 positive values"),
            (self.target_mean is None or len(self.target_mean) == 6, "target_mean must be 6 values"),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(f"McFusionConfig: {message}")

    @classmethod
    def presets(cls) -> dict:
        """Named presets: ``default`` (CPU-sized) and ``paper`` (the paper's settings)."""
        return {"default": cls(), "paper": cls.paper()}

    @classmethod
    def paper(cls) -> McFusionConfig:
        """The paper's settings; sizes the paper leaves open follow DeepVO (the encoder it cites).

        Input 184x608 as DeepVO-pytorch, full-width encoder, independent arms, BiLSTM 512 per
        direction (the paper states no size: DeepVO's 1000 on the 30,720 flattened conv6
        features would be ~250M parameters per camera), isotropic sigma as in the paper's
        formula, fusion inputs as stated (alpha, mu, sigma), ~70 epochs.
        """
        return cls(
            name="paper", image_size=(184, 608), encoder_width=1.0, encoder_dropout=0.2, encoder_last_dropout=0.5,
            lr=1e-3, lr_factor=0.7, share_encoder=False,
            lstm_hidden=512, lstm_layers=1, covariance="isotropic", fusion_hidden=256, fusion_rnn_hidden=256,
            fusion_sigma_input="sigma", epochs=70, epochs_fusion=70, camera_dropout=0.0, window=7, stride=3,
        )

