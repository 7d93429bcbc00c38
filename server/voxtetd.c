/* voxtetd: the job server (in progress). */
#include <stdio.h>

int main(void)
{
    fprintf(stderr, "voxtetd: the job server is not built yet\n");
    return 1;
}
