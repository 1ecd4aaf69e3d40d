#Estimation : least squares / RLS primitives(4.3.1) and the online projection estimator built on
#them(4.3); the membrane force model fit(4.4) belongs here too.
umanip_module(umanip_estimation SOURCES Rls.cpp OnlineCalibration.cpp ZoomScale.cpp MembraneModel.cpp MembraneVariants.cpp LIBS umanip_calibration
                  umanip_devices_api Eigen3::Eigen)
