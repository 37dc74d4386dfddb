"""InconSeg, PotCrackSeg and CLFT: each module registers its model into `luseg.models.registry`.

The registry imports every module of this package on first use (a plug-in: `luseg` never imports it
by name), so a new baseline is one module here plus its YAML in experiments/models/.
"""
