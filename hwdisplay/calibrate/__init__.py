"""Camera-based calibration of a prototype (``hwdisplay calibrate``): the steps that measure it.

=================  =============================================================================================
``boards.py``      ChArUco boards drawn at a panel's pixel grid, and their detection in a capture
``geometry.py``    the geometry step: camera pose from the front panel, each panel's homography (panel → layer pixel)
``response.py``    the response step: ramps per panel, the camera's response removed by bracketing, inverse LUTs
``warp.py``        a capture in a panel's pixel frame (the geometry step's pose and ``M``)
``backlight.py``   the backlight step (HDR): LEDs lit in sparse groups, the PSF, LED centres and gains fitted
``profile.py``     the run: the profile ``play`` reads, its report (``PROFILE.report.json``), the kept captures
=================  =============================================================================================
"""
