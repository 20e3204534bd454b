"""``raspectloc bench``: reproducible benchmark reports (accuracy, global localisation, speed)."""
