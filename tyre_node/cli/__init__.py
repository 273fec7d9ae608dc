"""Console entry points. Each subcommand lives in its own module and is imported lazily, so
that `tyre mf` never imports rclpy or torch."""


class UserError(Exception):
    """A problem with the command line or its files: reported without a traceback."""
