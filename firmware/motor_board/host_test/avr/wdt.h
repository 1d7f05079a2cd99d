#pragma once
#define WDTO_120MS 3
inline void wdt_enable(int) {}
inline void wdt_disable() {}
inline void wdt_reset() {}
