# PI controllers through the GCS 2 ASCII protocol (TCP or serial), plain POSIX; GcsProbe finds them
# without moving anything.
umanip_module(umanip_devices_pigcs
  SOURCES GcsTransport.cpp GcsClient.cpp PiStage.cpp GcsProbe.cpp
  LIBS umanip_devices_api)
