"""Errors that the CLI reports as one line with exit status 2."""


class Ego2MapError(Exception):
    """A problem with the user's input or environment; the message names the problem and the fix."""


class SceneError(Ego2MapError):
    """A scene file is missing, malformed or inconsistent."""


class RendererError(Ego2MapError):
    """No OpenGL context could be created, or a render request is invalid."""


class ConfigError(Ego2MapError):
    """A configuration file or override is invalid."""
