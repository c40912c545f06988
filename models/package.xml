<?xml version="1.0"?>
<!-- Declares the `lcdp` package so model directives can say
     package://lcdp/iiwa14/iiwa14.sdf (the folder holding this file is the
     package root). -->
<package format="2">
  <name>lcdp</name>
  <version>0.1.0</version>
  <description>Drake model files (SDF, model directives, scenarios) for lcdp.</description>
  <maintainer email="lcdp@example.com">lcdp</maintainer>
  <license>BSD-3-Clause</license>
</package>
