"""`ichain experiment`: the paper's claims measured on the car game — factored against monolithic, transfer."""
