"""Reading and writing flights: the boundary where all input is validated."""
from jaxnav.io.imu_csv import read_imu_csv, write_imu_csv, ImuData

__all__ = ["read_imu_csv", "write_imu_csv", "ImuData"]
