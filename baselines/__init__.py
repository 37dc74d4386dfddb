"""InconSeg, PotCrackSeg and CLFT, registered into `luseg.models.registry` (imported as a plug-in)."""
