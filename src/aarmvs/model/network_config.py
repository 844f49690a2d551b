"""The network's architecture options."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Literal

from aarmvs.errors import AarmvsError

#: Sub-hypothesis refinement of the streamed winner-take-all (:mod:`aarmvs.model.streaming`).
Refinement = Literal["none", "parabola", "window"]

LAYOUTS = ("v2", "paper")


@dataclass(frozen=True)
class NetworkConfig:
    """Which AA-RMVSNet to build.

    ``layout``: ``"v2"`` is the authors' released network (32-channel encoder, a 1x1 projection after
    each deformable conv; loads ``model_dtu_v2.ckpt``/``model_blended_v2.ckpt``); ``"paper"`` is the
    appendix table of the paper (16-channel encoder, deformable convs straight to 16/8/8 channels).
    ``intra_view_aa=False`` replaces the deformable convolutions by plain ones (same shapes);
    ``inter_view_aa=False`` averages the per-view costs without the reweighting network.
    """

    layout: str = "v2"
    intra_view_aa: bool = True
    inter_view_aa: bool = True

    def validate(self) -> "NetworkConfig":
        """Raises :class:`AarmvsError` for an unknown layout or non-boolean switches; returns self."""
        if self.layout not in LAYOUTS:
            raise AarmvsError(f"network layout must be one of {', '.join(LAYOUTS)}, got {self.layout!r}")
        for name in ("intra_view_aa", "inter_view_aa"):
            if not isinstance(getattr(self, name), bool):
                raise AarmvsError(f"network option {name} must be true or false, got {getattr(self, name)!r}")
        return self

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str, source: str = "network config") -> "NetworkConfig":
        """Parses :meth:`to_json` output; unknown keys and wrong types raise :class:`AarmvsError` naming
        ``source`` (the file the text came from)."""
        from aarmvs.io.decode import decode_fields, not_an_object, parse_document

        data = parse_document(text, source, "network config")
        if not isinstance(data, dict):
            raise not_an_object(source, "the network config", data)
        return cls(**decode_fields(data, cls, source, "config")).validate()
