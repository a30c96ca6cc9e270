"""SCPI instrument access: PyVISA transport and instrument profiles (no rclpy)."""
from .instrument_profiles import (
                                  PROFILES,
                                  InstrumentError,
                                  KeysightN6700,
                                  Readback,
                                  SupplyProfile,
                                  SupplySetup,
                                  make_profile,
                                  profile_names,
)
from .transport import ConnectionFault, VisaSettings, VisaTransport, decode_escapes

__all__ = ['PROFILES', 'ConnectionFault', 'InstrumentError', 'KeysightN6700', 'Readback',
           'SupplyProfile', 'SupplySetup', 'VisaSettings', 'VisaTransport', 'decode_escapes',
           'make_profile', 'profile_names']
