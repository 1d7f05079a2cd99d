// Minimal stand-ins for the Arduino core, so motor_board.ino compiles and runs on a PC
// (tests/test_motor_firmware.py). Time, pins and the UART are driven by harness.cpp.
#pragma once
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>

#define A0 14
#define A1 15
#define A2 16
#define A3 17
#define LOW 0
#define HIGH 1
#define INPUT 0
#define OUTPUT 1
#define INPUT_PULLUP 2

extern uint64_t harness_time_us;  // the harness's clock; micros() and millis() wrap like the real ones
extern uint8_t PIND, PCMSK2, PCIFR, PCICR, TCCR1B;
#define PCIF2 2
#define PCIE2 2

inline void pinMode(uint8_t, uint8_t) {}
void digitalWrite(uint8_t pin, uint8_t level);
inline int digitalRead(uint8_t) { return HIGH; }
void analogWrite(uint8_t pin, int value);
inline uint32_t micros() { return (uint32_t)harness_time_us; }
inline uint32_t millis() { return (uint32_t)(harness_time_us / 1000); }
inline void noInterrupts() {}
inline void interrupts() {}

struct HarnessSerial {
  void begin(unsigned long) {}
  int available();
  int read();
  size_t write(const uint8_t *data, size_t n);
};
extern HarnessSerial Serial;
