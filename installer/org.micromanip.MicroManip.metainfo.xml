<?xml version="1.0" encoding="UTF-8"?>
<component type="desktop-application">
  <id>org.micromanip.MicroManip</id>
  <name>MicroManip</name>
  <summary>Automated micromanipulation under an optical microscope</summary>
  <metadata_license>CC0-1.0</metadata_license>
  <project_license>GPL-3.0-or-later</project_license>
  <developer_name>MicroManip developers</developer_name>
  <description>
    <p>Operator software for a micromanipulation workstation under an optical microscope: three
    camera views with live overlays, visual servoing of the probe to a clicked target, autofocus,
    microscope calibration at any zoom, force feedback, pushing microspheres into patterns and
    compressing zebrafish embryos.</p>
    <p>A simulated workstation is the default, so everything runs without hardware; real backends
    drive GenICam cameras (GigE Vision, USB3 Vision) through Aravis, PI stages through the GCS
    protocol, and analog force sensors through Comedi.</p>
  </description>
  <launchable type="desktop-id">org.micromanip.MicroManip.desktop</launchable>
  <url type="homepage">https://micromanip.org/</url>
  <screenshots>
    <screenshot type="default">
      <caption>The operator window on the simulated workstation: the probe follows a circle</caption>
      <image>https://micromanip.org/screenshots/gui.png</image>
    </screenshot>
    <screenshot>
      <caption>After calibration: the grid the probe traced and the calibrated magnification</caption>
      <image>https://micromanip.org/screenshots/gui-calibrate.png</image>
    </screenshot>
  </screenshots>
  <content_rating type="oars-1.1"/>
  <releases>
    <release version="0.1.0" date="2026-12-18">
      <description>
        <p>First packaged release: the simulated workstation, the operator window, the
        chapter-5 experiments, and real cameras, PI stages and Comedi force sensors.</p>
      </description>
    </release>
  </releases>
  <provides>
    <binary>micromanip</binary>
    <binary>micromanip-cli</binary>
    <!-- the devices the udev rules open: PI's USB controllers, USB3 Vision cameras -->
    <modalias>usb:v1A72p*</modalias>
    <modalias>usb:v*p*d*dc*dsc*dp*icEFisc05ip*in*</modalias>
  </provides>
</component>
