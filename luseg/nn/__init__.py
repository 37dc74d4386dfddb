"""Neural-network building blocks shared by LuSeg, the baselines and new fusion variants."""
