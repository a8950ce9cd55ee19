from tests.calib.conftest import small_log  # noqa: F401  (the calibration tests' log)
