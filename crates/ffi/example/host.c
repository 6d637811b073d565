/* The semihosting calls of startup.c on a host: the same main.c built with the host's C
 * compiler against the host libmilsd.a must print the same lines as the Cortex-M7. */
#include <stdio.h>
#include <stdlib.h>

void semihost_print(const char *s) { fputs(s, stdout); }
void semihost_exit(int code) { exit(code); }
