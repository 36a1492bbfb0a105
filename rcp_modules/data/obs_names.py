"""Observation names in robomimic files and in the env, where they differ: the one place that maps
them (robosuite's ``object-state`` is a file's ``obs/object``)."""

__all__ = ["ENV_TO_FILE_OBS", "FILE_TO_ENV_OBS", "env_obs_name", "file_obs_name"]

ENV_TO_FILE_OBS = {"object-state": "object"}
"""robosuite observation name -> robomimic file name, where they differ."""
FILE_TO_ENV_OBS = {file: env for env, file in ENV_TO_FILE_OBS.items()}


def file_obs_name(name: str) -> str:
    """The name of an env observation in a robomimic file (``object-state`` -> ``object``)."""
    return ENV_TO_FILE_OBS.get(name, name)


def env_obs_name(name: str) -> str:
    """The env's name of an observation, given by either name (``object`` -> ``object-state``)."""
    return FILE_TO_ENV_OBS.get(name, name)
