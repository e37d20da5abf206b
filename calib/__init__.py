"""CMM-style camera and hand-eye calibration with the arm as the CMM."""
