<?xml version="1.0"?>
<package format="2">
  <name>lcdp</name>
  <version>0.1.0</version>
  <description>Model files of the lcdp scenes (referred to as package://lcdp/...).</description>
  <maintainer email="lcdp@localhost">lcdp</maintainer>
  <license>BSD-3-Clause</license>
</package>
