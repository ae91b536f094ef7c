# pyvisa-sim descriptions of the supplies the scpi backend's command tables are written for
# (test_scpi_models.py): each answers exactly the commands its maker's manual lists, and puts
# anything else in its error queue, so a table entry that the supply does not know fails the test.
spec: "1.1"
devices:
  kepco_bop:
    eom:
      TCPIP SOCKET: {q: "\n", r: "\n"}
      ASRL INSTR: {q: "\n", r: "\n"}
    error:
      error_queue:
        - q: "SYST:ERR?"
          default: '0,"No error"'
          command_error: '-113,"Undefined header"'
    dialogues:
      - q: "*IDN?"
        r: "KEPCO,BOP 36-6M,E1234,4.0"
      - q: "*RST"
      - q: "*CLS"
      - q: "*OPC?"
        r: "1"
      - q: "FUNC:MODE CURR"
      - q: "MEAS:VOLT?"
        r: "+0.00000E+00"
    properties:
      current:
        default: 0.0
        getter: {q: "MEAS:CURR?", r: "{:+.5E}"}
        setter: {q: "CURR {:f}"}
        specs: {min: -6.0, max: 6.0, type: float}
      compliance:
        default: 36.0
        getter: {q: "VOLT?", r: "{:.4f}"}
        setter: {q: "VOLT {:f}"}
        specs: {min: 0.0, max: 36.0, type: float}
      output:
        default: "OFF"
        getter: {q: "OUTP?", r: "{:s}"}
        setter: {q: "OUTP {:s}"}
        specs: {valid: ["ON", "OFF"], type: str}
  keysight_n6700:
    eom:
      TCPIP SOCKET: {q: "\n", r: "\n"}
    error:
      error_queue:
        - q: "SYST:ERR?"
          default: '+0,"No error"'
          command_error: '-113,"Undefined header"'
    dialogues:
      - q: "*IDN?"
        r: "Keysight Technologies,N6762A,MY1234,D.03"
      - q: "*RST"
      - q: "*CLS"
      - q: "*OPC?"
        r: "1"
      - q: "MEAS:VOLT?"
        r: "+0.00000E+00"
    properties:
      current:
        default: 0.0
        getter: {q: "MEAS:CURR?", r: "{:+.5E}"}
        setter: {q: "CURR {:f}"}
        specs: {min: 0.0, max: 6.0, type: float}
      compliance:
        default: 50.0
        getter: {q: "VOLT?", r: "{:.4f}"}
        setter: {q: "VOLT {:f}"}
        specs: {min: 0.0, max: 50.0, type: float}
      output:
        default: "OFF"
        getter: {q: "OUTP?", r: "{:s}"}
        setter: {q: "OUTP {:s}"}
        specs: {valid: ["ON", "OFF"], type: str}
      polarity:
        default: "NORM"
        getter: {q: "OUTP:REL:POL?", r: "{:s}"}
        setter: {q: "OUTP:REL:POL {:s}"}
        specs: {valid: ["NORM", "REV"], type: str}
  tdk_genesys:
    eom:
      TCPIP SOCKET: {q: "\n", r: "\n"}
    error:
      error_queue:
        - q: "SYST:ERR?"
          default: '0,"No error"'
          command_error: '-100,"Command error"'
    dialogues:
      - q: "*IDN?"
        r: "TDK-LAMBDA,GEN60-12.5,SN1234,1U:4.1"
      - q: "*RST"
      - q: "*CLS"
      - q: "*OPC?"
        r: "1"
      - q: "MEAS:VOLT?"
        r: "0.000"
    properties:
      current:
        default: 0.0
        getter: {q: "MEAS:CURR?", r: "{:.4f}"}
        setter: {q: "SOUR:CURR {:f}"}
        specs: {min: 0.0, max: 12.5, type: float}
      compliance:
        default: 60.0
        getter: {q: "SOUR:VOLT?", r: "{:.4f}"}
        setter: {q: "SOUR:VOLT {:f}"}
        specs: {min: 0.0, max: 60.0, type: float}
      output:
        default: "OFF"
        getter: {q: "OUTP:STAT?", r: "{:s}"}
        setter: {q: "OUTP:STAT {:s}"}
        specs: {valid: ["ON", "OFF"], type: str}
resources:
  TCPIP0::127.0.0.1::5025::SOCKET: {device: kepco_bop}
  TCPIP0::127.0.0.1::5026::SOCKET: {device: keysight_n6700}
  TCPIP0::127.0.0.1::5027::SOCKET: {device: tdk_genesys}
  ASRL1::INSTR: {device: kepco_bop}
