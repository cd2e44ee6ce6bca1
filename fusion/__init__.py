"""fusion: INS/GNSS fusion on the rotating Earth (memo NAWCWPNS TM 8128), built on GTSAM."""
__version__ = "0.1.0"

# --- eco: the Python API (fusion/api.py), imported on first use so `import fusion` stays light ---
_API = ("navigate", "filter", "smooth", "online", "read_trajectory", "export", "write_report", "write_validation")


def __getattr__(name):
    if name in _API:
        from fusion import api
        return getattr(api, name)
    raise AttributeError(f"module 'fusion' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_API))
# --- end eco ---
