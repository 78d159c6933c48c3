"""The application: the command line, its text, live sessions and steering, sweeps."""
