/* Bare-metal start-up for the C example: vector table, .data/.bss set-up, the FPU
 * switched on (the library is built for hard float), and semihosting calls. */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);

static int semihost(int op, const void *arg) {
    register int r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

/* SYS_WRITE0: QEMU prints it on its standard error. */
void semihost_print(const char *s) { semihost(0x04, s); }

void semihost_exit(int code) {
    /* SYS_EXIT with ADP_Stopped_ApplicationExit (exit status 0) or RunTimeErrorUnknown. */
    semihost(0x18, (const void *)(uintptr_t)(code == 0 ? 0x20026 : 0x20023));
    for (;;) {
    }
}

void Reset_Handler(void) {
    uint32_t *src = &_sidata, *dst = &_sdata;
    while (dst < &_edata) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0;
    /* CPACR: full access to CP10/CP11 (the FPU). */
    *(volatile uint32_t *)0xE000ED88 |= 0xFu << 20;
    __asm__ volatile("dsb\n isb");
    semihost_exit(main());
}

static void Fault_Handler(void) {
    semihost_print("fault\n");
    semihost_exit(1);
}

__attribute__((section(".vectors"), used)) static const void *vectors[16] = {
    &_estack, Reset_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
};
