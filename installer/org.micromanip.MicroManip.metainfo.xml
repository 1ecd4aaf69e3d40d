<?xml version="1.0" encoding="UTF-8"?>
<component type="desktop-application">
  <id>org.micromanip.MicroManip</id>
  <name>MicroManip</name>
  <summary>Automated micromanipulation under an optical microscope</summary>
  <metadata_license>CC0-1.0</metadata_license>
  <project_license>GPL-3.0-or-later</project_license>
  <description>
    <p>Operator software for a micromanipulation workstation: camera views with live overlays,
    visual servoing, autofocus, calibration, force feedback and pattern pushing.</p>
  </description>
  <launchable type="desktop-id">micromanip.desktop</launchable>
</component>
