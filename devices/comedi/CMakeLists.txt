# Analog force sensors through Comedi (data-acquisition boards). The backend (ComediForceSensor) is
# written against the AnalogInput seam; only ComediBoard.cpp includes comedilib.
umanip_module(umanip_devices_comedi
  SOURCES ComediForceSensor.cpp ComediBoard.cpp
  LIBS umanip_devices_api PkgConfig::COMEDI)
