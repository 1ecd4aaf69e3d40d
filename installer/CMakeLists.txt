# installer/: CPack DEB package, desktop entry, AppStream metadata.
if(UMANIP_BUILD_GUI)
  install(FILES micromanip.desktop DESTINATION share/applications)
  install(FILES org.micromanip.MicroManip.metainfo.xml DESTINATION share/metainfo)
endif()
install(FILES ${PROJECT_SOURCE_DIR}/resources/configs/workstation.sim.json
              ${PROJECT_SOURCE_DIR}/resources/configs/workstation.lab.example.json
        DESTINATION share/micromanip/configs)
# USB3 Vision cameras for the logged-in user (Debian's Aravis ships no rules).
install(FILES udev/70-micromanip-usb3vision.rules DESTINATION lib/udev/rules.d)

set(CPACK_GENERATOR "DEB")
set(CPACK_PACKAGE_NAME "micromanip")
set(CPACK_PACKAGE_VENDOR "MicroManip developers")
set(CPACK_PACKAGE_CONTACT "MicroManip developers <dev@micromanip.org>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "${PROJECT_DESCRIPTION}")
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
set(CPACK_DEBIAN_PACKAGE_SECTION "science")
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
include(CPack)
