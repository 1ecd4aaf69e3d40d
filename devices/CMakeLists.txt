# devices/: interfaces (api), the simulated workstation (sim), real backends (aravis, pigcs,
# comedi).
# No Qt here: CMake links none.
add_subdirectory(api)
add_subdirectory(sim)
add_subdirectory(pigcs)
if(ARAVIS_FOUND)
  add_subdirectory(aravis)
endif()
if(COMEDI_FOUND)
  add_subdirectory(comedi)
endif()
