// Runs motor_board.ino on a PC (tests/test_motor_firmware.py). Host bytes come from stdin,
// all available at t = 0; everything the board sends goes to stdout as one hex string.
// Scenario, one loop() call per millisecond:
//   0..25 ms     the host's bytes are processed
//   25..45 ms    10 edges on the left encoder's channel A, 2 ms apart
//   ..700 ms     no host traffic: the link watchdog stops the outputs (~250 ms), the edge
//                interval goes stale (~545 ms); micros() wraps at 200 ms
#include <stdio.h>
#include <vector>
#include "Arduino.h"

uint64_t harness_time_us = (1ULL << 32) - 200000;  // micros() wraps 200 ms in
uint8_t PIND = 0xFF, PCMSK2, PCIFR, PCICR, TCCR1B;
HarnessSerial Serial;
static std::vector<uint8_t> rx;
static size_t rx_pos;

int HarnessSerial::available() { return (int)(rx.size() - rx_pos); }
int HarnessSerial::read() { return rx_pos < rx.size() ? rx[rx_pos++] : -1; }
size_t HarnessSerial::write(const uint8_t *data, size_t n) {
  for (size_t i = 0; i < n; i++) printf("%02x", data[i]);
  return n;
}
void digitalWrite(uint8_t, uint8_t) {}
void analogWrite(uint8_t, int) {}

#include "../motor_board.ino"

int main() {
  int c;
  while ((c = getchar()) != EOF) rx.push_back((uint8_t)c);
  setup();
  for (int ms = 0; ms < 700; ms++) {
    if (ms >= 25 && ms < 45 && ms % 2 == 1) {
      PIND ^= 1 << 2;  // left channel A toggles
      PCINT2_vect();
    }
    loop();
    harness_time_us += 1000;
  }
  printf("\n");
  return 0;
}
