"""Identification from flight logs: streams to an aligned series, fits, and windowed model checks.

Nothing here knows a file format: the readers (reach_ca.logs) turn a ULog, ulog2csv CSV files or a
rosbag2 recording into `LogStreams`; `align` puts them on one clock (series), `identify` fits a
vehicle's level model to the airborne parts (fit), `model_check` flies that model from windows of
the log and counts the windows that stay inside its tube (windows). docs/levels.md walks through it.
"""
