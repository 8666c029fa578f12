# Sensor data sheets (SEO.md §6): measurement and mechanical power, in watts.
sensors:
  zed: {p_meas_w: 1.9, p_mech_w: 0.0, description: ZED stereo camera}
  navtech_cts350x: {p_meas_w: 21.6, p_mech_w: 2.4, description: Navtech CTS350-X radar}
  velodyne_hdl32e: {p_meas_w: 9.6, p_mech_w: 2.4, description: Velodyne HDL-32e LiDAR}
