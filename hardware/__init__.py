"""Flying the WOLF loop on a PX4 quadrotor: MAVSDK/pymavlink backends, LiDAR drivers, safety."""
