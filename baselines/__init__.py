"""Methods scored by thermalbench (DarkSLAM and the baselines); torch lives here."""
