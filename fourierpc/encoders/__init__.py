"""Point-cloud and image encoders: observations in, tokens ``[B, n, D]`` out.

Every encoder is an ``nn.Module`` with attributes ``token_dim`` (``D``), ``num_tokens`` (``n``, or ``None``
when it varies) and ``input_keys`` (the ``Observation`` fields it reads), and
``forward(obs: Observation) -> Tensor[B, n, D]``. Point encoders take their point feature map as the
constructor argument ``point_features`` (``None`` = ``FourierFeatures()``, the paper's method;
``CartesianFeatures()`` is the baseline), so "+ FF" is one line of YAML::

    encoder:
      class_path: PointPatch
      init_args:
        point_features: {class_path: CartesianFeatures}

Encoders are registered timm-style: [`list_encoders`][fourierpc.encoders.list_encoders] and
[`create_encoder`][fourierpc.encoders.create_encoder].
"""

# isort: off
# Import order is registration order, which is the order of list_encoders() and of the docs table.
from fourierpc.encoders.registry import create_encoder, get_encoder_class, list_encoders, register_encoder
from fourierpc.encoders.point_patch import PCM, PointPatch, PointPatchAttn
from fourierpc.encoders.dp3 import DP3
from fourierpc.encoders.point_transformer import PointTransformer
from fourierpc.encoders.image import PointMap, RGB
from fourierpc.encoders.multimodal import MultiModal
from fourierpc.encoders.blind import NoObservation

# isort: on

__all__ = [
    "DP3",
    "PCM",
    "RGB",
    "MultiModal",
    "NoObservation",
    "PointMap",
    "PointPatch",
    "PointPatchAttn",
    "PointTransformer",
    "create_encoder",
    "get_encoder_class",
    "list_encoders",
    "register_encoder",
]
