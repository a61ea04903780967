"""NCL: few-shot RGB + 1D-lidar traversability segmentation (An, Dang, Makedon)."""
