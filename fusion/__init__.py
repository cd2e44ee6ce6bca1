"""fusion: INS/GNSS fusion on the rotating Earth (memo NAWCWPNS TM 8128), built on GTSAM."""
__version__ = "0.1.0"
