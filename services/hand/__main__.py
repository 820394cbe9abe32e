from services.hand.service import main

main()
