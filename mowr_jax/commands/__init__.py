"""The subcommands of the ``mowr-jax`` command line (imported on use, after XLA flags are set)."""


def requested_devices(devices: int | None) -> int:
    """``--devices``, or every local device when it is not given (the CLI creates one per core)."""
    import jax

    return devices if devices is not None else len(jax.local_devices())
