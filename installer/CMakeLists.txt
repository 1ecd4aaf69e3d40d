# installer/: the Debian package (CPack DEB): the two programs, stripped; the desktop entry, its
# icon and the AppStream metainfo; the udev rules (USB3 Vision cameras, PI's USB controllers) with a
# postinst that reloads them; the default configs in /etc/micromanip as conffiles (the programs
# read /etc/micromanip/workstation.json when no --config is given); the README, copyright and
# changelog; the man pages, gzipped. `./dev package` builds it, checks its file list and runs
# lintian.
include(GNUInstallDirs)
set(UMANIP_APP_ID org.micromanip.MicroManip)

if(UMANIP_BUILD_GUI)
  install(FILES ${UMANIP_APP_ID}.desktop DESTINATION ${CMAKE_INSTALL_DATADIR}/applications)
  install(FILES ${UMANIP_APP_ID}.metainfo.xml DESTINATION ${CMAKE_INSTALL_DATADIR}/metainfo)
  install(FILES ${PROJECT_SOURCE_DIR}/resources/icons/${UMANIP_APP_ID}.svg
          DESTINATION ${CMAKE_INSTALL_DATADIR}/icons/hicolor/scalable/apps)
endif()
# The system's config: the simulated workstation until the lab edits it (a conffile: dpkg keeps the
# lab's edits on upgrade), and the lab example beside it.
install(FILES ${PROJECT_SOURCE_DIR}/resources/configs/workstation.sim.json
        DESTINATION /etc/micromanip RENAME workstation.json)
install(FILES ${PROJECT_SOURCE_DIR}/resources/configs/workstation.lab.example.json
        DESTINATION /etc/micromanip)
# Debian 12 packages put udev rules in /lib/udev/rules.d (udev reads /usr/lib too).
install(FILES udev/70-micromanip-usb3vision.rules udev/70-micromanip-pi.rules
        DESTINATION /lib/udev/rules.d)

# Documentation and man pages, gzipped without timestamps (gzip -n: reproducible, as lintian asks).
find_program(UMANIP_GZIP gzip REQUIRED)
set(doc_out ${CMAKE_CURRENT_BINARY_DIR}/doc)
set(gz_files)
foreach(src man/micromanip.1 man/micromanip-cli.1 changelog)
  get_filename_component(name ${src} NAME)
  add_custom_command(OUTPUT ${doc_out}/${name}.gz
    COMMAND ${CMAKE_COMMAND} -E make_directory ${doc_out}
    COMMAND ${UMANIP_GZIP} -9nc ${CMAKE_CURRENT_SOURCE_DIR}/${src} > ${doc_out}/${name}.gz
    DEPENDS ${src} VERBATIM)
  list(APPEND gz_files ${doc_out}/${name}.gz)
endforeach()
add_custom_target(umanip_docs ALL DEPENDS ${gz_files})
if(UMANIP_BUILD_GUI)
  install(FILES ${doc_out}/micromanip.1.gz DESTINATION ${CMAKE_INSTALL_MANDIR}/man1)
endif()
install(FILES ${doc_out}/micromanip-cli.1.gz DESTINATION ${CMAKE_INSTALL_MANDIR}/man1)
install(FILES ${doc_out}/changelog.gz copyright ${PROJECT_SOURCE_DIR}/README.md
        DESTINATION ${CMAKE_INSTALL_DATADIR}/doc/micromanip)

set(CPACK_GENERATOR "DEB")
set(CPACK_PACKAGE_NAME "micromanip")
set(CPACK_PACKAGE_VENDOR "MicroManip developers")
set(CPACK_PACKAGE_CONTACT "MicroManip developers <dev@micromanip.org>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "automated micromanipulation under an optical microscope")
set(CPACK_PACKAGE_DESCRIPTION
    "Operator software for a micromanipulation workstation under an optical\n"
    "microscope: camera views with live overlays, visual servoing, autofocus,\n"
    "microscope calibration, force feedback, pushing microspheres into patterns\n"
    "and compressing embryos. A simulated workstation is the default; real\n"
    "backends drive GenICam cameras through Aravis, PI stages through GCS 2 and\n"
    "analog force sensors through Comedi.")
string(REPLACE ";" "" CPACK_PACKAGE_DESCRIPTION "${CPACK_PACKAGE_DESCRIPTION}")
set(CPACK_PACKAGE_FILE_NAME_SUFFIX "")
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_DEBIAN_PACKAGE_SECTION "science")
set(CPACK_DEBIAN_PACKAGE_PRIORITY "optional")
set(CPACK_DEBIAN_PACKAGE_HOMEPAGE "https://micromanip.org/")
# The libraries the binaries link (dpkg-shlibdeps), and what they load at run time: Qt's platform
# plugins (xcb, offscreen, wayland) and the SVG icon engine (the window's icon), which no library
# dependency pulls in.
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
set(CPACK_DEBIAN_PACKAGE_DEPENDS "qt6-qpa-plugins, libqt6svg6")
set(CPACK_DEBIAN_PACKAGE_RECOMMENDS "udev")
set(CPACK_STRIP_FILES ON)
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA
    ${CMAKE_CURRENT_SOURCE_DIR}/postinst ${CMAKE_CURRENT_SOURCE_DIR}/postrm
    ${CMAKE_CURRENT_SOURCE_DIR}/conffiles)
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
include(CPack)
