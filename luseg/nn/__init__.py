"""Neural-network building blocks shared by LuSeg, the baselines and new fusion variants.

Modules, in reading order: weights (the one loader of weight files and its mismatch report; how a
published checkpoint maps onto a model), blocks, resnet, mit, vit.
"""
