"""Network parts: the pillar encoder, the SECOND-style backbone and neck, the detection heads."""
