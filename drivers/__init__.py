"""Hardware I/O of hwdisplay: panel output (GLFW windows and the virtual panel) and its timing record."""
