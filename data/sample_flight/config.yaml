# KF-GINS configuration written by fusion; units in the comments.
# Relative paths are relative to this file's folder.

imupath: "./imu.txt"
gnsspath: "./gnss.txt"
outputpath: "./output"
imudatalen: 7             # 7, or 8 with odometer speed
imudatarate: 200           # [Hz]
starttime: 300000.005          # [s of GPS week]
endtime: 300120            # [s], -1 = to the end

initpos: [35.685, -117.692, 696]    # lat [deg], lon [deg], ellipsoidal h [m]
initvel: [0, 0, 0]    # NED [m/s]
initatt: [0, 0, 30.0]    # roll, pitch, yaw [deg]
initposstd: [0.05, 0.05, 0.1]    # NED [m]
initvelstd: [0.05, 0.05, 0.05]    # NED [m/s]
initattstd: [0.1, 0.1, 0.5]    # [deg]

initgyrbias: [0, 0, 0]    # [deg/h]
initaccbias: [0, 0, 0]    # [mGal]
initgyrscale: [0, 0, 0]    # [ppm]
initaccscale: [0, 0, 0]    # [ppm]
initbgstd: [1.04403065089106, 1.04403065089106, 1.04403065089106]    # [deg/h]
initbastd: [298.257615838745, 298.257615838745, 298.257615838745]    # [mGal]
initsgstd: [150, 150, 150]    # [ppm]
initsastd: [300, 300, 300]    # [ppm]

imunoise:
  arw: [0.07, 0.07, 0.07]    # [deg/sqrt(h)]
  vrw: [0.05, 0.05, 0.05]    # [m/s/sqrt(h)]
  gbstd: [0.3, 0.3, 0.3]    # [deg/h]
  abstd: [49.03325, 49.03325, 49.03325]    # [mGal]
  gsstd: [150, 150, 150]    # [ppm]
  asstd: [300, 300, 300]    # [ppm]
  corrtime: 1    # [h]

antlever: [1.2, 0.1, -0.9]    # GNSS antenna in the body frame, forward-right-down [m]

# GNSS outages (OB_GINS keys): from outagetime, every outageperiod, drop outagelen [s]
isuseoutage: false
outagetime: 0
outagelen: 0
outageperiod: 0

# fusion extensions (ignored by KF-GINS)
gravity: wgs84    # wgs84 | grs80 | zonal
earth_model: rotating    # rotating | spherical | flat
