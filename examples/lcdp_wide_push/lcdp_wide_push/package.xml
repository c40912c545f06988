<?xml version="1.0"?>
<package format="2">
  <name>lcdp_wide_push</name>
  <version>0.1.0</version>
  <description>Model files of the push-return-wide example task (package://lcdp_wide_push/...).</description>
  <maintainer email="lcdp@localhost">lcdp</maintainer>
  <license>BSD-3-Clause</license>
</package>
