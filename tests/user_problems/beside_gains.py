"""A helper module beside the problem file (the loader must let the file import it)."""

WRONG_LYAPUNOV_GAIN = (-1.0, -0.2)  # the Lyapunov data's gain: not the controller's (-20, -20)
