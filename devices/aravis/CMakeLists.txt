# GenICam cameras through Aravis (the only target that includes Aravis/GLib).
umanip_module(umanip_devices_aravis
  SOURCES AravisCamera.cpp
  LIBS umanip_devices_api PkgConfig::ARAVIS)
