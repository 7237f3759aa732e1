/* startup.c: reset and fault handlers of the processor-in-the-loop image (Cortex-M4F).
 * Part of spinectl's PIL firmware (spinectl/templates/pil); not part of an export.
 *
 * Reset: enable the FPU (CP10, CP11 full access), copy .data from flash, zero .bss,
 * paint the stack below the current stack pointer with PIL_STACK_PAINT (for the
 * high-water mark, pil_stack_peak), then run main(). A fault ends QEMU through
 * semihosting with a nonzero status. No heap: the linker script defines no heap and no
 * `end` symbol, so any use of malloc fails to link. */
#include <stdint.h>

#define PIL_STACK_PAINT 0x5AFE5AFEu

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _sstack, _estack;
int main(void);
void pil_exit(int status);

void Reset_Handler(void);
void Fault_Handler(void);

__attribute__((section(".isr_vector"), used))
void (* const pil_vectors[16])(void) = {
  (void (*)(void))(&_estack), Reset_Handler,
  Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
  0, 0, 0, 0, Fault_Handler, Fault_Handler, 0, Fault_Handler, Fault_Handler,
};

void Reset_Handler(void) {
  volatile uint32_t* cpacr = (volatile uint32_t*)0xE000ED88u;
  volatile uint32_t* src;
  volatile uint32_t* dst;
  uint32_t sp;
  *cpacr |= 0xFu << 20;
  __asm__ volatile("dsb\n\tisb" ::: "memory");
  for (src = &_sidata, dst = &_sdata; dst < &_edata;) *dst++ = *src++;
  for (dst = &_sbss; dst < &_ebss;) *dst++ = 0;
  __asm__ volatile("mov %0, sp" : "=r"(sp));
  for (dst = &_sstack; (uint32_t)dst < sp - 64u;) *dst++ = PIL_STACK_PAINT;
  pil_exit(main());
}

/* Bytes of the stack used so far: from its top to the lowest word not still painted. */
uint32_t pil_stack_peak(void) {
  const uint32_t* p = &_sstack;
  while (p < &_estack && *p == PIL_STACK_PAINT) ++p;
  return (uint32_t)((const char*)&_estack - (const char*)p);
}

/* Bytes reserved for the stack by the linker script. */
uint32_t pil_stack_size(void) {
  return (uint32_t)((const char*)&_estack - (const char*)&_sstack);
}

void Fault_Handler(void) { pil_exit(99); }
