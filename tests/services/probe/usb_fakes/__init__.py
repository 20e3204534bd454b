"""Fake USB instruments at the pyusb boundary: the vendor libraries above them run unchanged.

- ``ocean``: an Ocean Optics USB2000+ (``FakeUSB2000Plus``) answering the OOI protocol as
  pyseabreeze speaks it, and ``FakeUSBBus`` whose ``find`` replaces ``usb.core.find``.
- ``wasatch``: a Wasatch Photonics spectrometer (``FakeWasatch``, ``FakeWasatchBus``) for
  Wasatch.PY (see its module docstring).

Importing a member needs pyusb (``usb``); tests ``pytest.importorskip("usb")`` first.
"""
