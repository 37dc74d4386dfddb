"""The NPO layout, as lab-sun/InconSeg's loader reads it.

    <root>/{train,validation,test}.txt      names such as 000164
    <root>/left/left<name>.png              RGB left image, 3 channels
    <root>/depth/depth<name>.png            single channel; units undocumented
    <root>/labels/label<name>.png           single channel, {0,1,2} (1 negative, 2 positive)

NPO has no scene tags (all ""). Its depth scale is unknown, so `metric` mode uses the full-scale
convention (luseg.data.depth) unless `depth_scale_m` is given. `luseg data import-npo-samples` writes
this layout from the public sample visualisations (relative depth, not metres).
"""

from __future__ import annotations

from luseg.data.base import RGBDDataset
from luseg.data.sample import SampleFiles


class NPO(RGBDDataset):
    """NPO reader; arguments as `RGBDDataset`."""

    dataset_name = "npo"

    def files_for(self, name: str) -> SampleFiles:
        return SampleFiles(
            name=name,
            rgb=self.root / "left" / f"left{name}.png",
            depth=self.root / "depth" / f"depth{name}.png",
            label=self.root / "labels" / f"label{name}.png",
        )
