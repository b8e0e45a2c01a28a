"""Reading and writing flights: the boundary where all input is validated (see docs/datasets.md)."""

from jaxnav.io.dataset import Dataset, make_dataset, read_dataset, summary, to_flight, write_dataset
from jaxnav.io.imu_csv import ImuData, read_imu_csv, write_imu_csv

__all__ = [
    "Dataset",
    "make_dataset",
    "read_dataset",
    "write_dataset",
    "to_flight",
    "summary",
    "ImuData",
    "read_imu_csv",
    "write_imu_csv",
]
