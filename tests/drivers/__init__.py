"""Tests of the drivers against golden bytes, references and scripted devices."""
